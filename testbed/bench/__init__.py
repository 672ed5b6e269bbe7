"""``testbed bench``: the performance figures, one module per area."""

__all__: list[str] = []
