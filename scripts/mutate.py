#!/usr/bin/env python
"""Term-level mutation testing of the DSC's control law and the plant's dynamics.

Each mutant deletes, or flips the sign of, one additive term of one expression in the
functions that implement (4)-(9), (12)-(13), (15) (:mod:`ffarm.control.dsc`, its compiled twin
:mod:`ffarm.control.dsc_kernel`, the 2x2 solvers of :mod:`ffarm.control.linalg`) or the plant's
(1) and (3) (:mod:`ffarm.physics.plant`), then runs the tests that cover them; a mutant no test
kills is a *survivor*. Sums are taken whole: ``a - (b + c)`` has the terms ``+a, -b, -c`` and
gives six mutants; a lone ``-x`` gives one (``x``); ``x += t`` gives two (the statement deleted,
``x -= t``).

Why not mutmut or cosmic-ray: both mutate operators one at a time (``+`` to ``-``, a constant
to another), not terms of a sum, so "delete ``rho1 J0^T J0 y2`` from (6)" is no mutant of
theirs; mutmut 3 also rewrites every function into a dispatching trampoline, which numba
cannot compile, and neither restricts itself to named functions.

Mutants run in-process, which makes a mutant cost a fraction of a second instead of a pytest
start: ``--jobs`` worker processes each import ffarm once with ``NUMBA_DISABLE_JIT=1`` (the
compiled kernels then run as Python, from the mutated source: no on-disk numba cache can serve
stale machine code, and their numerics are the same -- ``tests/test_dsc_kernel.py`` checks the
compiled code against the reference), and for each mutant replace the ``__code__`` of the one
mutated function by the mutated one (every reference to the function sees it), run the tests
with ``pytest.main``, and put the original code back. No file is written. Before any mutant,
each worker runs the tests unmutated: they must pass.

Usage: ``python scripts/mutate.py [--jobs 2] [--only dsc_kernel] [--list]``. Exit status 0 when
no mutant survives, 1 otherwise (the survivors are printed with their file, line and change).
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import copy
import importlib
import io
import json
import os
import subprocess
import sys
import threading
import time
import types
import warnings
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAST = ["tests/test_control_law.py"]
# (file, functions by qualified name, the tests that must kill its mutants)
TARGETS: list[tuple[str, tuple[str, ...], list[str]]] = [
    (
        "src/ffarm/control/dsc.py",
        (
            "DSCOptions.delta",
            "rbf",
            "DSCController.__init__",
            "DSCController.filter_gains",
            "DSCController._compensator",
            "DSCController._adapt",
            "DSCController._voltage",
        ),
        FAST,
    ),
    (
        "src/ffarm/control/dsc_kernel.py",
        ("_robot_constants", "_generalized", "_damped_solve", "_basis", "_weighted", "_adapt", "_period"),
        FAST,
    ),
    ("src/ffarm/control/linalg.py", ("spd_solve", "damped_solve"), FAST),
    (
        "src/ffarm/physics/plant.py",
        (
            "_segments",
            "_psi_constants",
            "segment_angles",
            "_unit",
            "ee_jacobian",
            "mass_matrix",
            "coriolis",
            "generalized",
            "torque",
            "current_rate",
            "accelerations",
            "state_derivative",
        ),
        FAST,
    ),
]

# Mutants that cannot change any result, with the reason; listed, not run. (file, function, the
# term as in the change's text "delete term +_X ...")
EQUIVALENT = {
    (
        "src/ffarm/control/dsc_kernel.py",
        "_period",
        "+_X",
    ): "_X = 0 (ee_pos is the first column of the observation rows), so row[_X + 1] is row[1] "
    "with _X deleted or negated"
}


@dataclass(frozen=True)
class Mutant:
    path: str  # relative to the repository
    function: str
    line: int
    change: str  # human-readable
    start: tuple[int, int]  # (line, col) of the replaced source segment, 1-based line
    end: tuple[int, int]
    replacement: str
    tests: tuple[str, ...]


def _terms(node: ast.expr, sign: int = 1) -> list[tuple[int, ast.expr]]:
    """The signed additive terms of a sum (parentheses and unary minus looked through)."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
        right = sign if isinstance(node.op, ast.Add) else -sign
        return _terms(node.left, sign) + _terms(node.right, right)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return _terms(node.operand, -sign)
    return [(sign, node)]


def _rebuild(terms: list[tuple[int, ast.expr]]) -> ast.expr:
    sign, first = terms[0]
    out: ast.expr = first if sign > 0 else ast.UnaryOp(ast.USub(), first)
    for sign, term in terms[1:]:
        out = ast.BinOp(out, ast.Add() if sign > 0 else ast.Sub(), term)
    return out


def _is_sum(node: ast.AST) -> bool:
    return (isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub))) or (
        isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub)
    )


def _maximal_sums(func: ast.AST) -> list[ast.expr]:
    """Sums not themselves a term-chain link of an enclosing sum, in source order."""
    inner: set[int] = set()
    for node in ast.walk(func):
        if _is_sum(node):
            children = [node.left, node.right] if isinstance(node, ast.BinOp) else [node.operand]
            inner.update(id(c) for c in children if _is_sum(c))
    # An axis given as -1 is an index, not a term: axis=1 is the same axis of a 2-d array.
    for node in ast.walk(func):
        if isinstance(node, ast.keyword) and node.arg == "axis":
            inner.add(id(node.value))
    found = [n for n in ast.walk(func) if _is_sum(n) and id(n) not in inner]
    return sorted(found, key=lambda n: (n.lineno, n.col_offset))


def _functions(tree: ast.Module) -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out[node.name] = node
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    out[f"{node.name}.{item.name}"] = item
    return out


def mutants_of(path: str, names: tuple[str, ...], tests: list[str]) -> list[Mutant]:
    source = (ROOT / path).read_text()
    functions = _functions(ast.parse(source))
    missing = set(names) - set(functions)
    if missing:
        raise SystemExit(f"mutate.py: {path} has no function(s) {sorted(missing)}")
    out: list[Mutant] = []
    for name in names:
        func = functions[name]
        body = func.body[1:] if ast.get_docstring(func) else func.body  # not the docstring
        holder = ast.Module(body=body, type_ignores=[])
        for node in _maximal_sums(holder):
            terms = _terms(node)
            where = dict(start=(node.lineno, node.col_offset), end=(node.end_lineno, node.end_col_offset))
            for j, (sign, term) in enumerate(terms):
                text = ast.unparse(term)
                variants = [("flip the sign of", [*terms[:j], (-sign, term), *terms[j + 1 :]])]
                if len(terms) > 1:
                    variants.insert(0, ("delete", terms[:j] + terms[j + 1 :]))
                for verb, new in variants:
                    change = f"{verb} term {'+-'[sign < 0]}{text} of `{ast.unparse(node)}`"
                    out.append(
                        Mutant(
                            path,
                            name,
                            node.lineno,
                            change,
                            replacement=f"({ast.unparse(_rebuild(copy.deepcopy(new)))})",
                            tests=tuple(tests),
                            **where,
                        )
                    )
        for node in ast.walk(holder):
            if isinstance(node, ast.AugAssign) and isinstance(node.op, (ast.Add, ast.Sub)):
                where = dict(start=(node.lineno, node.col_offset), end=(node.end_lineno, node.end_col_offset))
                op = ast.Sub() if isinstance(node.op, ast.Add) else ast.Add()
                flipped = ast.AugAssign(node.target, op, node.value)
                out.append(
                    Mutant(
                        path,
                        name,
                        node.lineno,
                        f"delete the update `{ast.unparse(node)}`",
                        replacement="pass",
                        tests=tuple(tests),
                        **where,
                    )
                )
                out.append(
                    Mutant(
                        path,
                        name,
                        node.lineno,
                        f"flip the update `{ast.unparse(node)}`",
                        replacement=ast.unparse(flipped),
                        tests=tuple(tests),
                        **where,
                    )
                )
    return out


def apply(source: str, m: Mutant) -> str:
    lines = source.splitlines(keepends=True)
    offsets = [0]
    for line in lines:
        offsets.append(offsets[-1] + len(line.encode()))
    data = source.encode()
    a = offsets[m.start[0] - 1] + m.start[1]  # ast columns are UTF-8 byte offsets
    b = offsets[m.end[0] - 1] + m.end[1]
    out = (data[:a] + m.replacement.encode() + data[b:]).decode()
    ast.parse(out)  # a mutant must still be valid Python
    return out


def _code_of(code: types.CodeType, qualname: str) -> types.CodeType | None:
    if code.co_qualname == qualname:
        return code
    for const in code.co_consts:
        if isinstance(const, types.CodeType) and (found := _code_of(const, qualname)):
            return found
    return None


def _function(path: str, qualname: str) -> types.FunctionType:
    module = importlib.import_module(path.removeprefix("src/").removesuffix(".py").replace("/", "."))
    obj = module
    for part in qualname.split("."):
        obj = getattr(obj, part)
    if not isinstance(obj, types.FunctionType):  # a compiled dispatcher: NUMBA_DISABLE_JIT is not in effect
        raise SystemExit(f"mutate.py: {path}:{qualname} is a {type(obj).__name__}, not a Python function")
    return obj


def _pytest(tests: tuple[str, ...]) -> bool:
    """True when ``tests`` pass (run in this process, output silenced)."""
    import pytest

    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        code = pytest.main(["-x", "-q", "-p", "no:randomly", "-p", "no:cacheprovider", "--no-header", *tests])
    return code == pytest.ExitCode.OK


def worker(shard: int, shards: int, only: str, rerun: Path | None) -> int:
    """Run every ``shards``-th mutant from ``shard``; one JSON line per mutant on stdout."""
    os.chdir(ROOT)
    mutants = select(only, rerun)[shard::shards]
    for tests in sorted({m.tests for m in mutants}):
        if not _pytest(tests):
            print(json.dumps({"error": f"the unmutated code fails {' '.join(tests)}"}), flush=True)
            return 2
    for k, m in enumerate(mutants):
        func = _function(m.path, m.function)
        original = func.__code__
        source = (ROOT / m.path).read_text()
        with warnings.catch_warnings():  # e.g. "'float' object is not subscriptable": the mutant will fail
            warnings.simplefilter("ignore", SyntaxWarning)
            new = _code_of(compile(apply(source, m), str(ROOT / m.path), "exec"), m.function)
        assert new is not None, m
        func.__code__ = new
        try:
            survived = _pytest(m.tests)
        finally:
            func.__code__ = original
        print(json.dumps({"index": shard + k * shards, "survived": survived}), flush=True)
    return 0


def select(only: str, rerun: Path | None) -> list[Mutant]:
    mutants = [m for path, names, tests in TARGETS if only in path for m in mutants_of(path, names, tests)]
    if rerun is not None:
        wanted = {
            line.removeprefix("SURVIVED ").strip()
            for line in rerun.read_text().splitlines()
            if line.startswith("SURVIVED ")
        }
        mutants = [m for m in mutants if f"{m.path}:{m.line} {m.function}: {m.change}" in wanted]
    return [m for m in mutants if equivalent(m) is None]


def equivalent(m: Mutant) -> str | None:
    """The reason ``m`` is an equivalent mutant (see :data:`EQUIVALENT`), or None."""
    term = m.change.removeprefix("delete term ").removeprefix("flip the sign of term ").split(" of `")[0]
    return EQUIVALENT.get((m.path, m.function, term))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--only", default="", help="only targets whose file path contains this text")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--rerun", type=Path, help="only the mutants a previous run's output lists as SURVIVED")
    parser.add_argument("--worker", default="", help=argparse.SUPPRESS)  # "k/n": run shard k of n in-process
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    if args.worker:
        shard, shards = (int(v) for v in args.worker.split("/"))
        return worker(shard, shards, args.only, args.rerun)
    mutants = select(args.only, args.rerun)
    skipped = [
        m
        for path, names, tests in TARGETS
        if args.only in path
        for m in mutants_of(path, names, tests)
        if equivalent(m) is not None
    ]
    for m in skipped:
        print(f"EQUIVALENT (not run) {m.path}:{m.line} {m.function}: {m.change}: {equivalent(m)}")
    if not mutants:
        parser.error(f"no mutant matches --only {args.only!r}" + (f" and --rerun {args.rerun}" if args.rerun else ""))
    for m in mutants:
        apply((ROOT / m.path).read_text(), m)  # every mutant parses
    if args.list:
        for m in mutants:
            print(f"{m.path}:{m.line} {m.function}: {m.change}")
        print(f"{len(mutants)} mutants")
        return 0

    started = time.perf_counter()
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    base = [sys.executable, __file__, "--only", args.only] + (["--rerun", str(args.rerun)] if args.rerun else [])
    workers = [
        subprocess.Popen([*base, "--worker", f"{k}/{args.jobs}"], stdout=subprocess.PIPE, text=True, env=env)
        for k in range(args.jobs)
    ]
    survivors: list[Mutant] = []
    done = 0
    lock = threading.Lock()
    failed: list[str] = []

    def collect(proc: subprocess.Popen) -> None:
        nonlocal done
        assert proc.stdout is not None
        for line in proc.stdout:
            record = json.loads(line)
            with lock:
                if "error" in record:
                    failed.append(record["error"])
                    continue
                done += 1
                if record["survived"]:
                    m = mutants[record["index"]]
                    survivors.append(m)
                    print(f"SURVIVED {m.path}:{m.line} {m.function}: {m.change}", flush=True)
                if done % 100 == 0:
                    print(
                        f"[{done}/{len(mutants)}] {len(survivors)} surviving, {time.perf_counter() - started:.0f} s",
                        flush=True,
                    )

    threads = [threading.Thread(target=collect, args=(proc,)) for proc in workers]
    for thread in threads:
        thread.start()
    for thread, proc in zip(threads, workers):
        thread.join()
        proc.wait()
    if failed or done != len(mutants) or any(proc.returncode for proc in workers):
        reason = "; ".join(failed) or "a worker failed"
        print(f"mutate.py: {reason} ({done} of {len(mutants)} mutants run)", file=sys.stderr)
        return 2
    by_file: dict[str, list[int]] = {}
    for m in mutants:
        by_file.setdefault(m.path, [0, 0])[0] += 1
    for m in survivors:
        by_file[m.path][1] += 1
    for path, (total, alive) in by_file.items():
        print(f"{path}: {total} mutants, {alive} surviving")
    print(
        f"{len(mutants)} mutants, {len(mutants) - len(survivors)} killed, {len(survivors)} surviving "
        f"({time.perf_counter() - started:.0f} s, {args.jobs} jobs)"
    )
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
