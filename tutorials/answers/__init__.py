"""Checked exercises for the tutorials: one module of hidden solutions per topic.

Each topic module (``answers.story``, ``answers.networks``, ...) defines
``check_exercise_1``, ``check_exercise_2``, ... built with :func:`exercise`. A notebook cell
reads::

    answer = None          # replace None by your answer
    check_exercise_1(answer)

With ``None`` (how the notebooks are stored and executed in CI) the checker runs on the
module's hidden solution, which must pass, and on a typical mistake, which must be refused, so
the check itself is tested every time the notebook runs. With your answer it says ``correct``
or raises an ``AssertionError`` that says what is wrong. Reading a topic module gives the
solutions away: try first.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["close", "exercise"]


def close(got, expected, tol: float, what: str) -> None:
    """Assert ``|got - expected| <= tol`` with a message naming ``what``."""
    got = float(got)
    assert abs(got - expected) <= tol, f"{what}: got {got:.6g}, expected {expected:.6g}"


def exercise(name: str, verify: Callable[[object], None], solution: Callable[[], object],
             mistake: Callable[[], object]) -> Callable[[object], bool]:
    """A checker ``check(answer=None) -> bool`` for one exercise.

    Args:
        name: how the exercise is called in messages ("exercise 2 of tutorial 05").
        verify: raises AssertionError (with a hint) unless its argument is a right answer.
        solution: returns the hidden right answer.
        mistake: returns a plausible wrong answer, which ``verify`` must refuse.

    Returns:
        ``check``: with an answer, verifies it (True, or AssertionError); with None, verifies
        the hidden solution and that the mistake is refused, and returns False (not attempted).
    """

    def check(answer=None) -> bool:
        if answer is not None:
            verify(answer)
            print(f"{name}: correct")
            return True
        verify(solution())
        try:
            verify(mistake())
        except AssertionError:
            pass
        else:
            raise RuntimeError(f"{name}: the checker accepted a wrong answer")
        print(f"{name}: not attempted yet (replace None by your answer; the checker itself was "
              f"tested on the hidden solution)")
        return False

    check.__name__ = check.__qualname__ = "check_" + name.split(" of ")[0].replace(" ", "_")
    check.__doc__ = f"Check your answer to {name} (None: test the checker on the solution)."
    return check
