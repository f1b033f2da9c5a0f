"""Reading fit files of format version 1 (``"policy-recognition fit"``, before result kinds).

Version 1 kept an EM fit's fields at the top level, the policy and initial distribution as
plain lists and the prior as a best-effort ``{"class", "module", "params"}`` that names no
registered kind; it is kept, unread, in ``extra["prior_v1"]`` (the prior is not rebuilt).
"""

from __future__ import annotations

from .codec import Reader, array

__all__ = ["upgrade_v1"]

_FIELDS = ("policy", "log_likelihood", "log_posterior", "history", "soft_history", "restarts",
           "converged", "n_iter", "initial", "seed", "seconds", "prior_state")


def _int_list(r: Reader, key: str, values) -> list[int]:
    if not isinstance(values, list) or not values:
        raise r.fail(key, "is not a non-empty list of integers")
    return [r.integer(key, 0, v, f"entry {i} ") for i, v in enumerate(values)]


def _probabilities(r: Reader, key: str, values, n: int) -> list[float]:
    if not isinstance(values, list) or len(values) != n:
        raise r.fail(key, f"must be a list of {n} probabilities (one per state of the policy)")
    out = []
    for s, p in enumerate(values):
        if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 1:
            raise r.fail(key, f"entry {s} is not a probability")
        out.append(float(p))
    return out


def upgrade_v1(data: dict, r: Reader) -> dict:
    """The version-2 record of a version-1 fit file (fields checked as they are moved)."""
    import torch

    policy = _int_list(r, "policy", r.get("policy"))
    result = {key: data[key] for key in _FIELDS if key in data}
    result["policy"] = array(torch.tensor(policy))
    result["initial"] = array(torch.tensor(_probabilities(r, "initial", r.get("initial"),
                                                          len(policy)), dtype=torch.float64))
    record = {key: value for key, value in data.items() if key not in _FIELDS}
    record.update(format_version=2, kind="em", result=result, prior=None)
    if data.get("prior") is not None:
        record["prior_v1"] = data["prior"]
    record.pop("format", None)
    return record
