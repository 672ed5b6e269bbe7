"""Review: Rerun recordings, figures, tables, the reproduction report."""

__all__: list[str] = []
