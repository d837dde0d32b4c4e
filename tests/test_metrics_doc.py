"""docs/metrics.md lists every column a run's ``metrics.csv`` can hold: every column of the committed runs'
files matches one of its entries, every column the code writes under a fixed name is one, and every entry
is still written by the code (the page cannot keep a column that no longer exists).

The page's entries are the backticked names in the first cell of its tables (those whose header starts with
``column``); a ``<k>``-style placeholder stands for any tag (``<i>``: an index). Reads text only: no torch."""

from __future__ import annotations

import ast
import re
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "metrics.md"
PLACEHOLDER = re.compile(r"<([A-Za-z_]+)>")
TAG = {"i": r"[0-9]+"}  # any other placeholder: a θ tag, a ψ name (letters, digits, '_', '.', '+', '-')
ANY_TAG = r"[A-Za-z0-9_.+-]+"
# the committed run folders: the experiments', the benchmarks' and the tests' own
METRICS_GLOBS = ("experiments/*/runs/*/*/metrics.csv", "benchmarks/results/**/metrics.csv", "tests/data/**/metrics.csv")
SOURCE_DIRS = ("torchrl_fpo", "recipes")
# where columns are written under fixed names: the rows of the two loops, and the diagnostics dicts
ROW_FILES = ("torchrl_fpo/trainer.py", "torchrl_fpo/baselines/aloq.py")
DIAGNOSTICS_FILES = (
    "torchrl_fpo/schedules.py",
    "torchrl_fpo/bo/surrogates.py",
    "torchrl_fpo/bo/model.py",
    "torchrl_fpo/baselines/enum.py",
    "torchrl_fpo/baselines/epopt.py",
    "torchrl_fpo/baselines/offer.py",
    "torchrl_fpo/baselines/aloq.py",
)
DIAGNOSTICS_NAMES = {"_diag", "diag", "last_diag", "out"}


def documented_entries(text: str) -> list[str]:
    """The column names and patterns of the page's tables, in order."""
    entries: list[str] = []
    in_table = False
    for line in text.splitlines():
        if not line.startswith("|"):
            in_table = False
            continue
        first = line.split("|")[1].strip()
        if first == "column":
            in_table = True
        elif in_table and not set(first) <= set("-: "):
            names = re.findall(r"`([^`]+)`", first)
            assert names, f"a row of a column table names no column: {line!r}"
            entries += names
    return entries


def pattern_regex(entry: str) -> re.Pattern:
    parts = PLACEHOLDER.split(entry)  # literal, placeholder, literal, ...
    return re.compile("".join(re.escape(p) if i % 2 == 0 else TAG.get(p, ANY_TAG) for i, p in enumerate(parts)))


@lru_cache(maxsize=None)
def _page() -> tuple[str, ...]:
    return tuple(documented_entries(PAGE.read_text()))


def _undocumented(columns, entries) -> list[str]:
    regexes = [pattern_regex(e) for e in entries]
    return sorted(c for c in set(columns) if not any(r.fullmatch(c) for r in regexes))


def _committed_headers() -> dict[str, list[str]]:
    headers = {}
    for pattern in METRICS_GLOBS:
        for path in sorted(ROOT.glob(pattern)):
            try:
                with open(path) as f:
                    line = f.readline()
            except FileNotFoundError:  # a run in progress replaced its file between the glob and the read
                continue
            if line.strip():
                headers[str(path.relative_to(ROOT))] = line.strip().split(",")
    return headers


@lru_cache(maxsize=None)
def _trees() -> dict[str, ast.Module]:
    files = sorted(p for d in SOURCE_DIRS for p in (ROOT / d).rglob("*.py") if "__pycache__" not in p.parts)
    return {str(p.relative_to(ROOT)): ast.parse(p.read_text(), filename=str(p)) for p in files}


def _target_name(node) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def _str_keys(d: ast.Dict) -> set[str]:
    return {k.value for k in d.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}


def fixed_columns() -> set[str]:
    """The columns the code writes under a fixed name: the keys of the two loops' ``row`` dicts, the policy
    optimisers' ``metrics_columns`` and the keys of the schedules', surrogates' and baselines' diagnostics."""
    trees, names = _trees(), set()
    for rel, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and isinstance(node.value, (ast.Dict, ast.Tuple)):
                targets = {_target_name(t) for t in node.targets}
                if rel in ROW_FILES and "row" in targets and isinstance(node.value, ast.Dict):
                    names |= _str_keys(node.value)
                if rel.startswith("torchrl_fpo/objectives/") and "metrics_columns" in targets:
                    names |= {e.value for e in node.value.elts if isinstance(e, ast.Constant)}
                if rel in DIAGNOSTICS_FILES and targets & DIAGNOSTICS_NAMES and isinstance(node.value, ast.Dict):
                    names |= _str_keys(node.value)
            if rel not in DIAGNOSTICS_FILES:
                continue
            if isinstance(node, ast.Call):  # diag.update(k=...), self._diag.update(k=...), dict(k=...)
                func = node.func
                if (
                    isinstance(func, ast.Attribute)
                    and func.attr == "update"
                    and _target_name(func.value) in DIAGNOSTICS_NAMES
                ) or (isinstance(func, ast.Name) and func.id == "dict"):
                    names |= {k.arg for k in node.keywords if k.arg is not None}
            if isinstance(node, ast.Assign):  # out["name"] = ...
                for t in node.targets:
                    if (
                        isinstance(t, ast.Subscript)
                        and _target_name(t.value) in DIAGNOSTICS_NAMES
                        and isinstance(t.slice, ast.Constant)
                        and isinstance(t.slice.value, str)
                    ):
                        names.add(t.slice.value)
    return names


def _fstring_prefixes() -> set[str]:
    """The literal pieces of the code's f-strings that come right before a ``{...}`` (``"R_theta_"`` of
    ``f"{prefix}R_theta_{tag}"``): what a pattern column's fixed part starts from."""
    out = set()
    for tree in _trees().values():
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):
                for a, b in zip(node.values, node.values[1:]):
                    if isinstance(a, ast.Constant) and isinstance(b, ast.FormattedValue):
                        out.add(a.value)
    return out


def _declared_per_theta_prefixes() -> set[str]:
    """``<name>_theta_`` for each per-θ figure a task declares in the package (``PerThetaDiagnostic("v", ...)``):
    the columns ``ExpectedReturnResult.per_node`` writes from a declaration rather than a literal."""
    out = set()
    for tree in _trees().values():
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", None) == "PerThetaDiagnostic"
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                out.add(f"{node.args[0].value}_theta_")
    return out


def test_the_page_has_its_tables():
    entries = _page()
    assert len(entries) >= 60, entries
    duplicates = sorted({e for e in entries if entries.count(e) > 1} - {"kl"})  # kl: TRPO's and PPO's
    assert not duplicates, duplicates


def test_every_column_of_the_committed_runs_is_documented():
    headers = _committed_headers()
    assert len(headers) >= 100, sorted(headers)  # the experiments' runs are there
    entries = _page()
    missing = {}
    for path, columns in headers.items():
        for c in _undocumented(columns, entries):
            missing.setdefault(c, path)
    assert not missing, "columns missing from docs/metrics.md (and a file that has each): " + ", ".join(
        f"{c} ({p})" for c, p in sorted(missing.items())
    )


def test_every_column_the_code_writes_by_name_is_documented():
    names = fixed_columns()
    # the collection itself still finds what it should (one of each writer)
    assert {
        "iteration",
        "wall_s",
        "kl",
        "clip_fraction",
        "step_fraction",
        "bo_refit",
        "gp_noise",
        "fitbo_xi",
        "bo_acq_value",
        "epopt_threshold",
        "offer_weight_max",
        "aloq_theta",
        "aloq_fit_s",
    } <= names, names
    missing = _undocumented(names, _page())
    assert not missing, f"columns the code writes that docs/metrics.md lacks: {missing}"


def test_every_documented_column_is_still_written_by_the_code():
    text = "\n".join((ROOT / rel).read_text() for rel in _trees())
    prefixes = [p for p in _fstring_prefixes() | _declared_per_theta_prefixes() if len(p) >= 3]
    assert {"v_theta_", "events_theta_"} <= _declared_per_theta_prefixes()  # the MuJoCo tasks' declarations
    stale = []
    for entry in _page():
        head = PLACEHOLDER.split(entry)[0]
        if head != entry:  # a pattern: its fixed start is (or extends) a piece of an f-string in the code
            if not any(head.startswith(p) for p in prefixes):
                stale.append(entry)
        elif not re.search(rf"""(["']){re.escape(entry)}\1|(?<![\w.]){re.escape(entry)}=""", text):
            stale.append(entry)
    assert not stale, f"docs/metrics.md lists columns the code no longer writes: {stale}"


def test_an_undocumented_column_fails():
    entries = [e for e in _page() if e != "gp_noise"]
    assert _undocumented(["iteration", "gp_noise", "R_theta_4", "gp_ls_fingerprint_3"], entries) == ["gp_noise"]
    assert _undocumented(["R_theta"], _page()) == ["R_theta"]  # a pattern needs its tag
