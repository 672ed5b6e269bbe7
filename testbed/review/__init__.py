"""Review: Rerun recordings, figures, tables, the reproduction report."""
