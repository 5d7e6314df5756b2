"""The bounded scalar search every threshold, gain and output stage is found by: Brent's
method (``scipy.optimize.minimize_scalar(method="bounded")``), then the interval's
endpoints and the starting value, keeping the best, so that a search never returns anything
worse than where it started (Brent alone never evaluates the endpoints, where a threshold
optimum often lies).
"""

from __future__ import annotations

from collections.abc import Callable

from scipy.optimize import minimize_scalar


class _Counter:
    def __init__(self, func: Callable[[float], float]):
        self.func, self.calls = func, 0

    def __call__(self, value: float) -> float:
        self.calls += 1
        return self.func(float(value))


def _search(
    func: Callable[[float], float], bounds: tuple[float, float], start: float, xatol: float
) -> tuple[float, int]:
    """Bounded Brent search, then the endpoints and the start; the best value and the number
    of evaluations."""
    f = _Counter(func)
    result = minimize_scalar(f, bounds=bounds, method="bounded", options={"xatol": xatol})
    best_x, best_f = float(result.x), float(result.fun)
    extra = [bounds[0], bounds[1]] + ([start] if bounds[0] < start < bounds[1] else [])
    for x in extra:
        value = f(x)
        if value < best_f:
            best_x, best_f = float(x), value
    return best_x, f.calls
