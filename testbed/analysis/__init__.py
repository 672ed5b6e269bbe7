"""Analysis: identification of the linear model, the certificate's delay map."""

__all__: list[str] = []
