"""``testbed bench``: the performance figures, one module per area."""
