"""The one exception family of the framework."""


class ModelError(ValueError):
    """Bad model or data: says what is wrong, where (trajectory, step, state), and how to fix it."""
