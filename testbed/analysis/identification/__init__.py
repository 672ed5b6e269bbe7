"""Parameter identification of the linear lateral model (``testbed identify``).

Modules:

* :mod:`.data` — the log format (columns, units), loading CSV / Parquet
  and validating it;
* :mod:`.model` — the linear model's simulated response to a log's
  measured steering and speed, with optional steering-actuator lag and dead time;
* :mod:`.fit` — least squares on that response, confidence intervals;
* :mod:`.validate` — multi-step prediction error over the delay horizon;
* :mod:`.excite` — excitation signals and logs from the MuJoCo plant;
* :mod:`.run` — one identification: fit on one log, validate on another (:func:`.run.identify`);
* :mod:`.report` — the TOML parameter set, the table and the plots, the output directory.
"""

__all__: list[str] = []
