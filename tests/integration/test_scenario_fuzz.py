"""Fuzz of the scenario input path (hypothesis): mutations of the shipped scenarios through ``encircle validate``
and ``encircle run``.

Mutations: deleted fields, values replaced by other types, extreme and non-finite floats, huge and negative
integers, unicode (control characters, NUL, right-to-left, astral) and bytes, deep nesting, huge lists (with
and without YAML aliases), unknown keys; whole files as random bytes, truncated YAML, YAML with bytes spliced
in, other encodings, non-mapping documents; ``--set`` overrides with random paths and values.

The property: exit 0 with complete outputs, or exit 2 with one line ``error: ...`` naming the file (or the
``--set`` pair) and nothing written; never a traceback, never a partial or hidden folder.

The commands run in-process through typer's ``CliRunner`` on the real ``encircle`` app (the same code as the
installed command: argument parsing, validation, resource guard, simulation, output staging); a sample goes
through the installed ``encircle`` as a subprocess. ``encircle run`` examples are kept short (``duration_s``
is overridden to 0.2 s, figures off).

Examples per property: ``ENCIRCLE_FUZZ_EXAMPLES`` (default 120, the CI size; ``scripts/fuzz.py`` runs
longer). Reproducible: derandomized unless ``ENCIRCLE_FUZZ_SEED`` is set; no example database is written.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
import tempfile
from collections import Counter
from functools import reduce
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hseed
from hypothesis import strategies as st
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import builtin_scenarios_dir, list_builtin_scenarios

EXAMPLES = int(os.environ.get("ENCIRCLE_FUZZ_EXAMPLES", "120"))
SEED = os.environ.get("ENCIRCLE_FUZZ_SEED")
TRIED: Counter = Counter()  # (property, exit code) -> examples tried

# the paper's scenarios, and one of the generated stress scenarios (scripts/make_stress_scenarios.py; the others
# have the same fields and differ only in size, which would only slow the runs and crowd out the rest)
NAMES = [n for n in list_builtin_scenarios() if not n.startswith(("stress-", "tight-"))] + ["stress-crossing-3d-v3"]
TEXTS = {n: (builtin_scenarios_dir() / f"{n}.yaml").read_text() for n in NAMES}
BASES = {n: yaml.safe_load(t) for n, t in TEXTS.items()}
RUN_OUTPUTS = {
    "metrics.json",
    "scenario.json",
    "timeseries.parquet",
    "targets.parquet",
    "distance.parquet",
    "pair_min_distance.parquet",
}
_EXE = Path(sys.executable).with_name("encircle")
ENCIRCLE = [str(_EXE)] if _EXE.exists() else [sys.executable, "-m", "encircle.cli.main"]


def fuzz_settings(n: int):
    def deco(f):
        f = settings(
            max_examples=max(1, n),
            deadline=None,
            derandomize=SEED is None,
            database=None,
            print_blob=True,
            suppress_health_check=list(HealthCheck),
        )(f)
        return hseed(int(SEED))(f) if SEED else f

    return deco


# ---------------------------------------------------------------------------------------- strategies
SPECIAL_FLOATS = [
    math.inf,
    -math.inf,
    math.nan,
    1e308,
    -1e308,
    1.7976931348623157e308,
    5e-324,
    -5e-324,
    0.0,
    -0.0,
    1e12,
    -1e12,
    1e5 + 1,
    1e6 + 1,
    1e-12,
    1e-300,
    2.0**63,
]
SPECIAL_INTS = [0, -1, 1, 2**31, 2**63, 2**64, -(2**63), 10**30, 10**400]
UNICODE = [
    "\x00",
    "\n",
    "\r\n",
    "\t",
    "\x85",
    "\u2028",
    "\u2029",
    "\x0b",
    "\x0c",
    "\x1c",
    "\x9b",
    "",
    "\x1b[31m",
    "\u202e",
    "\ufeff",
    "\U0001f681",
    "é",
    "[/bold]",
    "$x^",
    "'",
    '"',
    "\\",
    "null",
    "~",
    ".inf",
    "- a",
    "{a: 1}",
    "&a",
    "*a",
    "!!python/object",
]

floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(), st.floats(-1e6, 1e6))
ints = st.one_of(st.sampled_from(SPECIAL_INTS), st.integers())
texts = st.one_of(st.sampled_from(UNICODE), st.text(max_size=24), st.text(st.characters(codec="utf-8"), max_size=8))
scalars = st.one_of(floats, ints, texts, st.none(), st.booleans(), st.binary(max_size=12))


def _nest(depth: int, kind: str):
    leaf: object = 0
    return reduce(lambda acc, _: [acc] if kind == "list" else {"k": acc}, range(depth), leaf)


deep = st.builds(_nest, st.integers(2, 60), st.sampled_from(["list", "dict"]))
huge = st.builds(
    lambda n, shape, shared: (
        ([[0.0, 0.0]] * n if shared else [[float(i), 0.0] for i in range(n)])
        if shape == "pairs"
        else ([0] * n if shared else list(range(n)))
    ),
    st.sampled_from([1_001, 20_000, 100_001]),
    st.sampled_from(["pairs", "flat"]),
    st.booleans(),
)
containers = st.one_of(
    st.lists(scalars, max_size=4),
    st.dictionaries(texts, scalars, max_size=3),
    st.lists(st.lists(floats, min_size=2, max_size=2), max_size=3),
)
values = st.one_of(scalars, containers, deep, huge)


def _paths(data) -> list[tuple]:
    out, stack = [], [((), data)]
    while stack:
        path, node = stack.pop()
        if isinstance(node, dict):
            items = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))
        else:
            continue
        for k, v in items[:50]:
            out.append((*path, k))
            stack.append(((*path, k), v))
    return out


def _get(data, path):
    for k in path:
        data = data[k]
    return data


def _retype(v):
    """The same value as another type: a number as text, a list as a mapping, text as a list..."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return [v] if isinstance(v, int) else str(v)
    if isinstance(v, str):
        return [v]
    if isinstance(v, list):
        return {str(i): x for i, x in enumerate(v)}
    if isinstance(v, dict):
        return list(v.values())
    return "x"


@st.composite
def mutated_scenarios(draw):
    name = draw(st.sampled_from(NAMES))
    data = copy.deepcopy(BASES[name])
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        path = draw(st.sampled_from(paths))
        parent = _get(data, path[:-1])
        op = draw(st.sampled_from(["delete", "replace", "replace", "retype", "add", "perturb", "perturb"]))
        old = parent[path[-1]]
        if op == "perturb" and isinstance(old, (int, float)) and not isinstance(old, bool):
            # a plausible value: most of these still validate, so the run path gets odd but valid set-ups
            parent[path[-1]] = draw(
                st.one_of(
                    st.sampled_from([0, -1, 0.5, 2, 10, 1000]).map(lambda f, old=old: type(old)(old * f)),
                    st.floats(-1e3, 1e3) if isinstance(old, float) else st.integers(-10, 1000),
                )
            )
        elif op == "delete":
            del parent[path[-1]]
        elif op in ("replace", "perturb"):
            parent[path[-1]] = draw(values)
        elif op == "retype":
            parent[path[-1]] = _retype(parent[path[-1]])
        else:
            target = parent if isinstance(parent, dict) else data
            key = draw(st.one_of(texts, st.sampled_from(["Rc", "duration", "type", "seed", "agents", "id"])))
            target[key] = draw(scalars)
    return name, data


def _dump(data) -> str:
    return yaml.dump(data, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), allow_unicode=True, sort_keys=False)


@st.composite
def raw_files(draw) -> bytes:
    text = TEXTS[draw(st.sampled_from(NAMES))]
    raw = text.encode("utf-8")
    kind = draw(st.sampled_from(["bytes", "truncate", "splice", "encoding", "top-level", "unicode"]))
    if kind == "bytes":
        return draw(st.binary(max_size=600))
    if kind == "truncate":
        return raw[: draw(st.integers(0, len(raw)))]
    if kind == "splice":
        at = draw(st.integers(0, len(raw)))
        junk = draw(
            st.one_of(
                st.sampled_from([b"\xff", b"\x00", b"\xc3\x28", b"\xed\xa0\x80", b"\t", b"\r", b"\x1b"]),
                st.binary(min_size=1, max_size=8),
            )
        )
        return raw[:at] + junk + raw[at:]
    if kind == "encoding":
        return text.encode(draw(st.sampled_from(["utf-16", "utf-32", "cp1252", "utf-8-sig"])), errors="replace")
    if kind == "top-level":
        return _dump(draw(st.one_of(scalars, st.lists(scalars, max_size=3), deep))).encode("utf-8", "surrogatepass")
    at = draw(st.integers(0, len(text)))
    return (text[:at] + draw(texts) + text[at:]).encode("utf-8", "surrogatepass")


# ---------------------------------------------------------------------------------------- the property
def _check(prop: str, result, folder: Path, scenario: Path, out: Path | None) -> None:
    exc = result.exception
    assert exc is None or isinstance(exc, SystemExit), f"{type(exc).__name__}: {exc}"
    code = result.exit_code
    TRIED[(prop, code)] += 1
    assert "Traceback" not in result.output
    assert code in (0, 2), f"exit {code}: {result.output[-2000:]}"
    left = sorted(p.name for p in folder.iterdir())
    if code == 2:
        lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, result.stderr
        assert lines[0].startswith("error: ")
        assert str(scenario) in lines[0] or lines[0].startswith("error: --set"), lines[0]
        assert left == [scenario.name], left  # nothing written: no output, no staged or log folder
    elif out is not None:
        assert left == sorted([scenario.name, out.name]), left
        names = {p.name for p in out.iterdir()}
        assert RUN_OUTPUTS <= names, names
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["n_agents"] >= 1
    else:
        assert left == [scenario.name], left
        assert result.stdout.startswith("ok "), result.stdout


def _validate(prop: str, content: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.yaml"
        p.write_bytes(content)
        _check(prop, CliRunner().invoke(app, ["validate", str(p)]), Path(d), p, None)


def _run(prop: str, content: bytes, data=None, extra_sets: list[str] = ()) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.yaml"
        p.write_bytes(content)
        out = Path(d) / "OUT"
        sets = ["--set", "duration_s=0.2"]
        log = data.get("log") if isinstance(data, dict) else None
        if isinstance(log, dict) and "dir" in log:
            sets += ["--set", "log.dir=null"]  # a fuzzed log.dir would write outside the test folder
        args = ["run", str(p), "-o", str(out), *sets, *extra_sets, "--no-animation", "--no-plots"]
        _check(prop, CliRunner().invoke(app, args), Path(d), p, out)


@fuzz_settings(EXAMPLES)
@given(mutated_scenarios())
def fuzz_validate_mutations(case):
    _validate("validate mutations", _dump(case[1]).encode("utf-8", "surrogatepass"))


@fuzz_settings(EXAMPLES // 2)
@given(raw_files())
def fuzz_validate_raw_files(content):
    _validate("validate raw files", content)


@fuzz_settings(max(8, EXAMPLES // 8))
@given(mutated_scenarios())
def fuzz_run_mutations(case):
    _run("run mutations", _dump(case[1]).encode("utf-8", "surrogatepass"), case[1])


@st.composite
def set_pairs(draw) -> list[str]:
    name = draw(st.sampled_from(NAMES))
    paths = _paths(BASES[name])
    pairs = []
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.booleans()):
            key = ".".join(str(k) for k in draw(st.sampled_from(paths)))
        else:
            key = draw(st.one_of(texts, st.sampled_from(["a..b", ".x", "groups.9.id", "agents.x", "seed.x", "", "duration_s"])))
        kind = draw(st.integers(0, 2))
        if kind == 0:
            value = repr(draw(st.one_of(st.floats(-100, 100), st.integers(0, 100))))
        elif kind == 1:
            value = (
                yaml.dump(
                    draw(st.one_of(scalars, containers)),
                    Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper),
                    default_flow_style=True,
                    allow_unicode=True,
                )
                .strip()
                .removesuffix("...")
                .strip()
            )
        else:
            value = draw(texts)
        pairs.append(f"{key}={value}" if draw(st.integers(0, 9)) else key)
    return [name, *[x for p in pairs for x in ("--set", p)]]


@fuzz_settings(max(8, EXAMPLES // 6))
@given(set_pairs())
def fuzz_run_set_overrides(args):
    name, *sets = args
    _run("run --set", TEXTS[name].encode("utf-8"), BASES[name], sets)


@fuzz_settings(max(3, EXAMPLES // 40))
@given(st.one_of(mutated_scenarios().map(lambda c: _dump(c[1]).encode("utf-8", "surrogatepass")), raw_files()))
def fuzz_validate_subprocess(content):
    """The installed command: a traceback would show here even if the in-process runner hid one."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.yaml"
        p.write_bytes(content)
        r = subprocess.run(
            [*ENCIRCLE, "validate", str(p)], capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "80"}
        )
        TRIED[("validate subprocess", r.returncode)] += 1
        assert "Traceback" not in r.stdout + r.stderr, r.stderr
        assert r.returncode in (0, 2), r.stderr
        if r.returncode == 2:
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith("error: ") and str(p) in lines[0], r.stderr
        assert sorted(x.name for x in Path(d).iterdir()) == ["s.yaml"]


FUZZERS = [fuzz_validate_mutations, fuzz_validate_raw_files, fuzz_run_mutations, fuzz_run_set_overrides, fuzz_validate_subprocess]


def _report(prop: str) -> str:
    by_code = {code: n for (p, code), n in sorted(TRIED.items()) if p == prop}
    return f"{prop}: {sum(by_code.values())} tried, exit codes {by_code}"


def test_fuzz_validate_mutations():
    fuzz_validate_mutations()
    print(_report("validate mutations"))
    assert TRIED[("validate mutations", 2)] > 0  # the mutations do reach the error path


def test_fuzz_validate_raw_files():
    fuzz_validate_raw_files()
    print(_report("validate raw files"))
    assert TRIED[("validate raw files", 2)] > 0


def test_fuzz_run_mutations():
    fuzz_run_mutations()
    print(_report("run mutations"))
    assert TRIED[("run mutations", 0)] > 0 and TRIED[("run mutations", 2)] > 0  # both outcomes are exercised


def test_fuzz_run_set_overrides():
    fuzz_run_set_overrides()
    print(_report("run --set"))
    assert TRIED[("run --set", 2)] > 0


def test_fuzz_validate_subprocess():
    fuzz_validate_subprocess()
    print(_report("validate subprocess"))
