"""Exceptions raised by torchik."""


class NotFittedError(ValueError):
    """Raised when a model or quantizer is used before ``fit`` was called.

    Subclasses ``ValueError`` so that callers catching bad-value errors also catch it.
    """
