"""The simulator's access to the compiled glue kernels (:mod:`encircle.kernels.glue`): used for swarms of
:data:`GLUE_MIN_N` agents and more when numba is installed (they give the numpy code's numbers bit for
bit; below that size numpy's few passes cost no more than a kernel call)."""

from __future__ import annotations

from types import ModuleType

GLUE_MIN_N = 2000

_fast: ModuleType | None | bool = False  # False: not looked up yet; None: numba not installed


def compiled(n: int) -> ModuleType | None:
    """:mod:`encircle.kernels.fast` for a swarm of n agents, or None (numpy)."""
    global _fast
    if n < GLUE_MIN_N:
        return None
    if _fast is False:
        try:
            from encircle.kernels import fast
        except ImportError:  # pragma: no cover - numba not installed
            _fast = None
        else:
            _fast = fast
    return _fast  # type: ignore[return-value]
