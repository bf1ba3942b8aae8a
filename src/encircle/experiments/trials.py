"""Paired Monte Carlo trials, shared by ``encircle compare`` and ``encircle sweep``.

A trial is ``(scenario dict, method, k, keep_log)``. Trial 0 is the scenario as written; trial k ≥ 1
re-seeds every ``smooth_random`` target (a different path) and the noise (scenario seed + 1000 k), so
trial k is the same draw for every method or parameter value it is run with (:func:`trial_dict`).
:func:`run_trial` simulates one trial and returns its metrics row (and, if asked, the log for the
figures); :func:`run_jobs` runs many in a local process pool, serially, or as Ray tasks on a cluster.
Same seeds, same numbers on every path (only the measured ``control_ms`` differs).

Ray clusters with token authentication (on by default in current Ray): the driver reads the token the
way Ray does, from ``RAY_AUTH_TOKEN``, else the file ``RAY_AUTH_TOKEN_PATH`` names, else
``~/.ray/auth_token``; a missing or rejected token is one :class:`RuntimeError` line saying what to do.
"""

from __future__ import annotations

import copy
import logging
import os
import socket
import sys
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from encircle.config.scenario import load_scenario_dict

RAY_MIN = "2.30"
RAY_HINT = f"Ray is not installed: pip install 'encircle[ray]' (or pip install 'ray>={RAY_MIN}')"
TOKEN_FILE = "~/.ray/auth_token"
TOKEN_DOC = "https://docs.ray.io/en/latest/ray-security/token-auth.html"

METRICS = [
    ("encirclement_time_s", "encirclement time (s)"),
    ("min_distance_m", "min distance (m)"),
    ("max_tracking_error_m", "max tracking error (m)"),
    ("mean_tracking_error_m", "mean tracking error (m)"),
    ("collisions", "collisions"),
    ("control_ms", "computation time (ms, median)"),
]


def trial_dict(base: dict, k: int) -> dict:
    """The scenario dict of trial ``k`` (a copy; ``base`` itself for k = 0)."""
    d = copy.deepcopy(base)
    if k == 0:
        return d
    d["seed"] = int(d.get("seed", 0)) + 1000 * k
    for t in d.get("targets", []):
        tr = t.get("trajectory", {})
        if tr.get("type") == "smooth_random":
            tr["seed"] = int(tr.get("seed", 0)) + 7919 * k
    return d


def run_trial(args, metrics_out: dict | None = None) -> tuple[dict, dict | None]:
    """``(base, method, k, keep_log)`` → (metrics row, log arrays for the figures or None); the run's whole
    metrics dict goes to ``metrics_out["metrics"]`` when that is given."""
    base, method, k, keep_log = args
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate

    d = trial_dict(base, k)
    d["method"] = method
    scn = load_scenario_dict(d, f"{d.get('name')}[trial {k}, {method}]")
    res = simulate(scn)
    m = compute_metrics(res)
    if metrics_out is not None:
        metrics_out["metrics"] = m
    row = {
        "method": method,
        "trial": k,
        "encirclement_time_s": m["encirclement_time_s"],
        "min_distance_m": m["min_distance_m"],
        "max_tracking_error_m": m["max_tracking_error_m"],
        "mean_tracking_error_m": m["mean_tracking_error_m"],
        "collisions": m["collisions"],
        "control_ms": m["control_time_ms"]["median"],
    }
    log = None
    if keep_log and hasattr(res.log, "pos"):  # a streamed log (a very large trial) keeps no arrays to plot
        L = res.log
        log = {
            "t": L.t,
            "pos": L.pos,
            "vel": L.vel,
            "track_err": L.track_err,
            "nn_dist": L.nn_dist,
            "target_pos": L.target_pos,
            "group_of": res.mission.group_of,
            "ids": res.mission.ids,
            "Rs": scn.avoidance.Rs_m,
        }
    return row, log


def mean_std(vals) -> tuple[float | None, float | None, int]:
    """Mean, sample std and count of the values that are not None."""
    v = np.array([x for x in vals if x is not None], dtype=float)
    if len(v) == 0:
        return None, None, 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)


def run_jobs(
    jobs,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    fn: Callable = run_trial,
    executor=None,
) -> list:
    """``fn(job)`` for every job, results in completion order: in ``executor`` if given, else as Ray tasks on
    the cluster at ``ray_address`` (``host:port``, ``auto``, ``ray://...``; ``local`` starts one in this
    process), else serially with one worker, else in a local process pool of ``workers`` (default one per
    CPU). ``progress(done, total)`` after each result. ``fn`` must be importable (a module-level function)."""
    if ray_address is not None and executor is None:
        return _run_on_ray(jobs, ray_address, progress, fn)
    out: list = []

    def collect(result):
        out.append(result)
        if progress:
            progress(len(out), len(jobs))

    if executor is None:
        workers = workers or min(len(jobs), os.cpu_count() or 1)
        if workers <= 1:
            for j in jobs:
                collect(fn(j))
            return out
    own = executor is None
    ex = executor or ProcessPoolExecutor(max_workers=workers)
    try:
        for f in as_completed([ex.submit(fn, j) for j in jobs]):
            collect(f.result())
    finally:
        if own:
            ex.shutdown()
    return out


def _run_on_ray(jobs, address: str, progress, fn) -> list:
    try:
        import ray
    except ImportError:
        raise RuntimeError(RAY_HINT) from None
    started = not ray.is_initialized()
    if started:
        connect_ray(address)
    out: list = []
    try:
        remote = ray.remote(fn)
        pending = [remote.remote(j) for j in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            out.extend(ray.get(done))
            if progress:
                progress(len(out), len(jobs))
    finally:
        if started:
            ray.shutdown()
    return out


def connect_ray(address: str) -> None:
    """``ray.init`` for ``address`` ('local' or '' starts a cluster in this process); a cluster that does
    not answer, or refuses the authentication token, is a one-line :class:`RuntimeError`."""
    import ray

    kw: dict[str, Any] = dict(
        ignore_reinit_error=True, log_to_driver=False, include_dashboard=False, logging_level=logging.WARNING
    )
    if address in ("local", ""):
        ray.init(**kw)
        return
    _check_reachable(address)
    path = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if path and not os.environ.get("RAY_AUTH_TOKEN", "").strip() and _driver_uses_tokens() and not _readable_token(Path(path)):
        raise RuntimeError(token_problem(address))  # Ray aborts the process on such a file
    auth_error = getattr(ray.exceptions, "AuthenticationError", None)  # Ray ≥ 2.52
    failure = None
    with _quiet_refusals() as log:
        try:
            ray.init(address=address, **kw)
        except Exception as exc:
            failure = exc
            _shutdown_quietly(ray)
    if failure is None:
        return
    # Ray ≥ 2.61 raises AuthenticationError; earlier ones log the refusal, retry, and give up with a
    # ConnectionError (a driver without RAY_AUTH_MODE=token on a cluster that has it)
    if (auth_error is not None and isinstance(failure, auth_error)) or (isinstance(failure, ConnectionError) and log.refused):
        raise RuntimeError(token_problem(address)) from None
    if isinstance(failure, ConnectionError):
        raise RuntimeError(f"cannot connect to the Ray cluster at {address}: {_first_line(failure)}") from None
    raise failure


def token_source() -> str | None:
    """Where Ray reads its authentication token from, in Ray's order of precedence: the ``RAY_AUTH_TOKEN``
    variable, the file ``RAY_AUTH_TOKEN_PATH`` names, ``~/.ray/auth_token``; None if none is set."""
    if os.environ.get("RAY_AUTH_TOKEN", "").strip():
        return "RAY_AUTH_TOKEN"
    if os.environ.get("RAY_AUTH_TOKEN_PATH"):
        return f"RAY_AUTH_TOKEN_PATH={os.environ['RAY_AUTH_TOKEN_PATH']}"
    if _readable_token(Path(TOKEN_FILE).expanduser()):
        return TOKEN_FILE
    return None


def token_problem(address: str) -> str:
    """One line: why the cluster at ``address`` refused this driver, and what to do."""
    where = (
        f"put the cluster's token (`ray get-auth-token` on its head node prints it) in RAY_AUTH_TOKEN, in a file "
        f"named by RAY_AUTH_TOKEN_PATH, or in {TOKEN_FILE}"
    )
    disabled = "; a cluster started with RAY_AUTH_MODE=disabled needs RAY_AUTH_MODE=disabled here too"
    src = token_source()
    if not _driver_uses_tokens():
        mode = os.environ.get("RAY_AUTH_MODE")
        here = f"RAY_AUTH_MODE={mode} here" if mode else "RAY_AUTH_MODE is not set here"
        what = f"it uses token authentication and this driver does not ({here}): set RAY_AUTH_MODE=token before starting, and"
        disabled = ""
    elif src and src.startswith("RAY_AUTH_TOKEN_PATH="):
        if _readable_token(Path(os.environ["RAY_AUTH_TOKEN_PATH"])):
            what = f"the token in {src} was rejected:"
        else:
            what = f"{src} is not a readable, non-empty token file:"
    elif src:
        what = f"the token from {src} was rejected:"
    else:
        what = "an authentication token is needed and none was found:"
    return f"Ray cluster at {address}: {what} {where}{disabled} (see {TOKEN_DOC})"


def _driver_uses_tokens() -> bool:
    """Whether this process's Ray runs with token authentication (Ray reads RAY_AUTH_MODE when it starts:
    'token' is the default from Ray 2.61 on, 'disabled' before)."""
    try:
        # ray's _raylet.pyi lacks both, the compiled module has them (Ray >= 2.52)
        from ray._raylet import AuthenticationMode, get_authentication_mode  # type: ignore[attr-defined]
    except ImportError:  # Ray < 2.52: no token authentication
        return False
    try:
        return get_authentication_mode() == AuthenticationMode.TOKEN
    except Exception:
        return os.environ.get("RAY_AUTH_MODE", "").strip().lower() == "token"


def _readable_token(p: Path) -> bool:
    try:
        return bool(p.read_text().strip())
    except OSError:
        return False


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """A plain ``host:port`` that nothing listens on fails at once (Ray itself retries for minutes)."""
    if "://" in address or ":" not in address:
        return  # 'auto', ray:// client addresses: Ray resolves them
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        return
    host = host.strip("[]")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise RuntimeError(
            f"no Ray cluster answers at {address} ({exc.strerror or exc}): start one with "
            f"`ray start --head --port={port}` or check --ray"
        ) from None


class _quiet_refusals:
    """While the block runs, file descriptor 2 (where Ray's C++ core logs) goes through a pipe: lines that
    report a refused authentication token are held back (the caller says it in one line, with what to
    do), everything else goes on to stderr as it comes. ``refused``: whether such a line was seen."""

    MARKS = (b"InvalidAuthToken", b"Unauthenticated")

    def __enter__(self):
        self.refused = False
        self._thread = None
        try:
            sys.stderr.flush()
            r, w = os.pipe()
        except (OSError, ValueError):  # no usable stderr: nothing to filter
            return self
        self._saved = os.dup(2)
        os.dup2(w, 2)
        os.close(w)
        self._thread = threading.Thread(target=self._pump, args=(r,), name="ray-stderr", daemon=True)
        self._thread.start()
        return self

    def _pump(self, r: int) -> None:
        rest = b""
        try:
            while chunk := os.read(r, 65536):
                *lines, rest = (rest + chunk).split(b"\n")
                for line in lines:
                    self._emit(line + b"\n")
            if rest:
                self._emit(rest)
        finally:
            os.close(r)

    def _emit(self, line: bytes) -> None:
        if any(m in line for m in self.MARKS):
            self.refused = True
            return
        view = memoryview(line)
        while view:
            view = view[os.write(self._saved, view) :]

    def __exit__(self, *exc) -> None:
        if self._thread is None:
            return
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._saved, 2)  # the pipe's last write end: the pump reads to its end and stops
        self._thread.join(timeout=5)
        os.close(self._saved)


def _first_line(exc: BaseException) -> str:
    s = str(exc).strip()
    return s.splitlines()[0] if s else type(exc).__name__


def _shutdown_quietly(ray) -> None:
    try:
        ray.shutdown()
    except Exception:  # a half-made connection may have nothing to shut down
        pass


def plot_trial_logs(logs: dict, names: list[str], path: Path) -> None:
    """One row per name in ``logs``: trajectories, speeds, tracking error and distance to the nearest
    quadrotor over time (Fig. 9 of the paper for a method comparison)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [m for m in names if m in logs]
    fig, axes = plt.subplots(len(ms), 4, figsize=(16, 3.0 * len(ms)), squeeze=False)
    for r, m in enumerate(ms):
        L = logs[m]
        ax = axes[r]
        for i in range(L["pos"].shape[1]):
            ax[0].plot(L["pos"][:, i, 1], L["pos"][:, i, 0], lw=1)
            ax[1].plot(L["t"], np.linalg.norm(L["vel"][:, i, :2], axis=1), lw=0.8)
            ax[2].plot(L["t"], L["track_err"][:, i], lw=0.8)
            ax[3].plot(L["t"], L["nn_dist"][:, i], lw=0.8)
        for j in range(L["target_pos"].shape[1]):
            ax[0].plot(L["target_pos"][:, j, 1], L["target_pos"][:, j, 0], "k--", lw=1)
        ax[3].axhline(L["Rs"], color="r", ls="--", lw=0.8)
        ax[0].set_aspect("equal", adjustable="datalim")
        ax[0].set_ylabel(f"{m}\nnorth (m)")
        ax[1].set_ylabel("speed (m/s)")
        ax[2].set_ylabel("tracking error (m)")
        ax[2].set_ylim(0, 3)
        ax[3].set_ylabel("distance to nearest (m)")
        ax[3].set_ylim(0, 5)
        for a in ax:
            a.grid(alpha=0.3)
    for a, lbl in zip(axes[-1], ["east (m)", "t (s)", "t (s)", "t (s)"]):
        a.set_xlabel(lbl)
    fig.suptitle("Fig. 9: trajectories, speeds, tracking error and distance between adjacent quadrotors (trial 1)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
