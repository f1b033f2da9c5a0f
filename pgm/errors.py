"""The one exception family of the framework."""


class ModelError(ValueError):
    """Bad model or data: says what is wrong, where (trajectory, step, state), and how to fix it."""


class ImpossibleData(ModelError):
    """The observations have probability zero under the model (names trajectory and step)."""
