"""Results on disk: one path (:func:`save` / :func:`load`) for every estimator's result.

:mod:`~inference.results.files` (the file format), :mod:`~inference.results.kinds` (each
result type's codec, :func:`register_result`), :mod:`~inference.results.codec` (exact JSON
values and a validating reader). ``save_fit`` / ``load_fit`` / ``FitRecord`` are the names of
the first stage, kept as aliases.
"""

from .files import FORMAT, FORMAT_VERSION, Loaded, load, save, to_record
from .kinds import register_result

#: Aliases of the first stage's names.
FitRecord = Loaded
fit_to_dict = to_record


def save_fit(path, result, model=None, *, prior=None, extra=None):
    """:func:`save` (the first stage's name and argument order)."""
    return save(path, result, model, prior=prior, extra=extra)


load_fit = load

__all__ = ["FORMAT", "FORMAT_VERSION", "FitRecord", "Loaded", "fit_to_dict", "load", "load_fit",
           "register_result", "save", "save_fit", "to_record"]
