"""Parameter identification of the linear lateral model (``testbed identify``).

Modules:

* :mod:`~testbed.identification.data` — the log format (columns, units), loading CSV / Parquet
  and validating it;
* :mod:`~testbed.identification.model` — the linear model's simulated response to a log's
  measured steering and speed, with optional steering-actuator lag and dead time;
* :mod:`~testbed.identification.fit` — least squares on that response, confidence intervals;
* :mod:`~testbed.identification.validate` — multi-step prediction error over the delay horizon;
* :mod:`~testbed.identification.excite` — excitation signals and logs from the MuJoCo plant;
* :mod:`~testbed.identification.report` — the TOML parameter set, the table and the plots.
"""
