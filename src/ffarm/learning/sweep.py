"""A training sweep: several seeds and hyperparameter values of ``ffarm train``, on this machine or on Ray.

::

    ffarm train --seeds 0-4 --backend ray --out runs/x                      # runs/x/seed-0 ... seed-4
    ffarm train --seeds 0-2 --sweep learning_rate=1e-3,3e-4 --out runs/y    # runs/y/learning_rate=0.001/seed-0 ...

Every run is one ordinary ``ffarm train`` run (:func:`ffarm.learning.training.train`) of the
sweep's options with its own ``--seed`` and ``--set KEY=VALUE`` items, in its own folder
``OUT/[KEY=VALUE__...]/seed-S`` (:func:`expand`); its ``metadata.json`` records the single
``ffarm train`` command that repeats it, and its numbers are that command's. ``--sweep KEY=V1,V2``
takes TOML values (``policy_kwargs.net_arch=[64,64],[256,256]`` is two lists; a value that is
no TOML is a string); repeated ``--sweep`` options give every combination, each with every seed.

Every run is one job of the job runner (:mod:`ffarm.jobs`): ``backend="local"`` runs them one
after the other in this process; ``backend="ray"`` runs each as one Ray task of ``--threads``
CPUs (a local Ray, or the cluster at ``address``). One progress bar counts the agent steps of the whole sweep.

## Resuming, and where the files are

A rerun of the same sweep skips the finished runs (``metadata.json`` says ``finished``, with
the same command: a folder holding another run is refused, unless ``--overwrite``, which
restarts every run) and resumes the others from their newest checkpoint (``--resume``), or
starts them afresh when they have none. A Ray task returns the bytes of its run's result
files (``model.zip``, ``policy.toml``, ``metadata.json``, ``evaluations.json``, the curve) and
the driver writes them (atomically, ``metadata.json`` last), so ``--out`` needs no shared
filesystem. A task whose node sees the driver's ``--out`` (this machine, or a shared
filesystem: it finds the token the driver wrote to ``OUT/sweep.json``) trains in place, so
its checkpoints are the driver's; on a node that does not, it trains in a scratch folder of
that node (:func:`scratch_dir`), and an interrupted run resumes from its checkpoint only when
its rerun lands on the same node (else it restarts). ``OUT/sweep.json`` lists the runs, their
status and final evaluation. A run that fails is reported and the others go on (exit status 1);
Ctrl-C cancels the tasks: a running one saves a checkpoint first, as ``ffarm train`` does,
within :data:`CANCEL_GRACE`, after which its worker is killed (:mod:`ffarm.jobs`;
the run then resumes from its previous checkpoint, every checkpoint being written atomically).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import re
import socket
import tempfile
import time
import tomllib
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ffarm.cluster import check_backend
from ffarm.files import Json, atomic_write, json_bytes, lock_folder, toml_value
from ffarm.jobs import Done, Job, Progress, Report, Runner, resume
from ffarm.learning.hyperparams import TrainConfig, TrainingError, _parse_value, make_plan
from ffarm.learning.training import OUT_FILES, train
from ffarm.scoring.store import code_fingerprint

SWEEP_FILE = "sweep.json"
REPORT_INTERVAL = 0.5  # s between two progress reports of a run (and two looks at them)
CANCEL_GRACE = 5.0  # s the cancelled tasks get to save their checkpoint before their workers are killed


class SweepError(RuntimeError):
    """Runs of a sweep failed (``ffarm train`` exits with status 1); the others are done."""


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its folder under the sweep's ``--out`` and its :class:`TrainConfig`."""

    name: str  # e.g. "seed-0" or "learning_rate=0.001/seed-0"
    config: TrainConfig
    values: Json  # the --sweep values of this run


@dataclass
class RunOutcome:
    """What a run sends back: its status and the bytes of its result files (:data:`OUT_FILES`)."""

    status: str
    files: dict[str, bytes]


def parse_sweep(items: Sequence[str]) -> list[tuple[str, list[Any]]]:
    """``["KEY=V1,V2", ...]`` -> ``[(KEY, [v1, v2]), ...]`` (module docstring); :class:`TrainingError` if malformed."""
    parsed: list[tuple[str, list[Any]]] = []
    for item in items:
        key, sep, text = (part.strip() for part in item.partition("="))
        if not (sep and key and text):
            raise TrainingError(f"--sweep takes KEY=V1,V2,... (e.g. learning_rate=1e-3,3e-4), got {item!r}")
        try:  # the values as one TOML array, so that commas inside lists and strings stay
            values = tomllib.loads(f"v = [{text}]")["v"]
        except tomllib.TOMLDecodeError:
            values = [_parse_value(part.strip()) for part in text.split(",")]
        literals = [toml_value(v) for v in values]
        if len(set(literals)) < len(literals):
            raise TrainingError(f"--sweep {key}: a value is given more than once in {text!r}")
        if key in (k for k, _ in parsed):
            raise TrainingError(f"--sweep {key} given more than once; give all its values in one: {key}=V1,V2")
        parsed.append((key, values))
    return parsed


def _folder(key: str, value: Any) -> str:
    """``KEY=VALUE`` as a folder name: ``net_arch=[64, 64]`` is ``net_arch=64-64``, ``vec_env="dummy"`` ``vec_env=dummy``."""
    literal = re.sub(r"[][{}\"' ]", "", toml_value(value)).replace(",", "-")
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", f"{key}={literal}")


def expand(base: TrainConfig, seeds: Sequence[int], sweeps: Sequence[tuple[str, list[Any]]] = ()) -> list[SweepRun]:
    """The runs of a sweep: every combination of the ``sweeps`` values (``--set`` items after
    ``base.overrides``), each with every seed, in ``base.out``/[KEY=VALUE__...]/seed-S."""
    if not seeds:
        raise TrainingError("--seeds: give at least one seed")
    if base.work_dir is not None:
        raise TrainingError("--work-dir is one run's; a sweep keeps each run's checkpoints in its folder (RUN/work)")
    runs = []
    for combo in itertools.product(*[[(key, value) for value in values] for key, values in sweeps]):
        group = "__".join(_folder(key, value) for key, value in combo)
        overrides = [*base.overrides, *(f"{key}={toml_value(value)}" for key, value in combo)]
        for seed in seeds:
            name = f"{group}/seed-{seed}" if group else f"seed-{seed}"
            tensorboard = None if base.tensorboard is None else str(Path(base.tensorboard) / name)  # one folder per run
            config = dataclasses.replace(
                base,
                seed=seed,
                overrides=overrides,
                out=str(Path(base.out) / name),
                tensorboard=tensorboard,
                resume=False,
                progress=False,
            )
            runs.append(SweepRun(name, config, dict(combo)))
    if len({run.name for run in runs}) < len(runs):
        raise TrainingError("--sweep: two values give the same folder name; write them differently")
    return runs


def scratch_dir(out: str) -> Path:
    """Where a node that does not see the driver's ``--out`` trains the run of folder ``out``
    (the same folder for every rerun on that node, so that its checkpoints resume)."""
    digest = hashlib.sha256(str(Path(out).resolve()).encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / "ffarm-sweep" / digest


def _progress_callback(report: Callable[[int], None]) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Report(BaseCallback):
        """Tells ``report`` the model's timesteps (counted from 0, also when resumed) every :data:`REPORT_INTERVAL`."""

        last = 0.0

        def _on_step(self) -> bool:
            if time.monotonic() - self.last >= REPORT_INTERVAL:
                self.last = time.monotonic()
                report(self.num_timesteps)
            return True

    return Report()


def run_one(
    config: TrainConfig,
    report: Callable[[int], None] | None = None,
    sweep_file: str | None = None,
    token: str | None = None,
    code: str | None = None,
    log: Callable[[str], None] = lambda message: None,
) -> RunOutcome:
    """Train one run of a sweep, in its folder when this process sees the driver's ``sweep_file``
    holding ``token`` (or when no ``sweep_file`` is given), else in :func:`scratch_dir`; resume
    it from its newest checkpoint, or restart it over its own partial files; its files' bytes.

    ``report`` is told the run's agent steps now and then (:data:`REPORT_INTERVAL`). ``code``: the
    driver's :func:`~ffarm.scoring.store.code_fingerprint`, checked first (a node with
    another ffarm would train another run). The body of a sweep's Ray task.
    """
    if code is not None and code != code_fingerprint():
        raise TrainingError(
            f"node {socket.gethostname()} runs another ffarm source than the driver; "
            "install the same ffarm on every node of the cluster"
        )
    out = Path(config.out)
    if sweep_file is not None and _token(Path(sweep_file)) != token:
        out = scratch_dir(config.out)
    if not config.overwrite:
        if any((out / "work" / "checkpoints").glob("model_*_steps.zip")):
            config = dataclasses.replace(config, resume=True)
        elif out.is_dir() and any(out.iterdir()):  # this run's own files, before its first checkpoint
            config = dataclasses.replace(config, overwrite=True)
    config = dataclasses.replace(config, out=str(out))
    result = train(config, log=log, extra_callbacks=[] if report is None else [_progress_callback(report)])
    files = {name: (out / name).read_bytes() for name in OUT_FILES if (out / name).is_file()}
    return RunOutcome(result.metadata["status"], files)


def _token(sweep_file: Path) -> str | None:
    try:
        return json.loads(sweep_file.read_text()).get("token")
    except (OSError, ValueError, AttributeError):
        return None


def _absolute(config: TrainConfig) -> TrainConfig:
    """``config`` with its folder and files as absolute paths: a Ray worker's working folder is not the driver's."""
    files = {
        name: str(Path(value).resolve())
        for name in ("scenario", "hyperparams")
        if (value := getattr(config, name)) is not None and Path(value).is_file()
    }
    return dataclasses.replace(config, out=str(Path(config.out).resolve()), **files)


def _metadata(run: SweepRun) -> Json | None:
    try:
        meta = json.loads((Path(run.config.out) / "metadata.json").read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) else None


def _state(run: SweepRun) -> tuple[str, None]:
    """The run's result as the resume rule reads it (:func:`ffarm.jobs.resume`), from the driver's disk: ``"done"``
    (finished, with the same command), ``"other"`` (its folder holds a run of another command) or ``"todo"``."""
    meta = _metadata(run)
    if meta is None:
        return "todo", None
    if meta.get("command") != run.config.command:
        return "other", None
    finished = meta.get("status") == "finished" and (Path(run.config.out) / "model.zip").is_file()
    return "done" if finished else "todo", None


def _store(run: SweepRun, outcome: RunOutcome) -> None:
    """Write a run's returned files into its folder (``metadata.json`` last: it marks the run finished),
    leaving those already there with the same bytes (a task that trained in place)."""
    for name in sorted(outcome.files, key=lambda name: name == "metadata.json"):
        path, data = Path(run.config.out) / name, outcome.files[name]
        if not (path.is_file() and path.read_bytes() == data):
            atomic_write(path, data)


class _Sweep:
    """The driver's bookkeeping: the runs' failures, and ``sweep.json``."""

    def __init__(self, runs: Sequence[SweepRun], out: Path, command: str) -> None:
        self.runs, self.file, self.command = runs, out / SWEEP_FILE, command
        self.token = uuid.uuid4().hex  # tells a task whether its node sees this folder
        self.failures: dict[str, str] = {}
        self.write()

    def rows(self) -> list[Json]:
        rows = []
        for run in self.runs:
            meta = _metadata(run) or {}
            final = meta.get("final_evaluation") or {}
            rows.append(
                {
                    "name": run.name,
                    "seed": run.config.seed,
                    "values": run.values,
                    "status": "failed" if run.name in self.failures else meta.get("status", "not started"),
                    "error": self.failures.get(run.name),
                    "timesteps": meta.get("timesteps"),
                    "final_p_pos": final.get("p_pos"),
                    "final_energy": final.get("energy"),
                }
            )
        return rows

    def write(self) -> None:
        atomic_write(self.file, json_bytes({"command": self.command, "token": self.token, "runs": self.rows()}))


def run_sweep(
    runs: Sequence[SweepRun],
    out: str | Path,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    command: str = "",
    log: Callable[[str], None] = lambda message: None,
) -> list[Json]:
    """Run (or resume) the sweep's ``runs`` (:func:`expand`) under ``out``; the rows of ``sweep.json``.

    Checks every run's arguments before any runs (:class:`TrainingError`, also for a folder that
    holds another run, unless the runs overwrite). Raises :class:`SweepError` when runs failed
    (after the others are done) and ``KeyboardInterrupt`` when interrupted (module docstring).
    """
    try:
        check_backend(backend, address)
    except ValueError as err:
        raise TrainingError(str(err)) from None
    timesteps = [make_plan(run.config).timesteps for run in runs]
    _, todo, _ = resume(range(len(runs)), lambda i: _state(runs[i]))
    other = [runs[i].name for i in todo if _state(runs[i])[0] == "other" and not runs[i].config.overwrite]
    if other:
        raise TrainingError(
            f"--out {out}: {', '.join(other)} hold(s) a run of another command (see its metadata.json): "
            "give a new --out, or --overwrite to restart every run"
        )
    todo = [i for i in range(len(runs)) if runs[i].config.overwrite or i in todo]
    log(
        f"ffarm train: a sweep of {len(runs)} run(s): {len(runs) - len(todo)} finished already, "
        f"{len(todo)} to run ({backend})"
    )
    with lock_folder(Path(out), "ffarm train"):  # one sweep per folder: FolderError names the one running
        sweep = _Sweep(runs, Path(out), command)
        done = sum(t for i, t in enumerate(timesteps) if i not in todo)
        bar = Progress(sum(timesteps), done, desc="ffarm train sweep", unit="step", enabled=progress)
        try:
            if backend == "local":
                _run_local(sweep, todo, timesteps, bar, log)
            elif todo:
                _run_ray(sweep, todo, timesteps, bar, address)
        finally:
            bar.close()
    if sweep.failures:
        raise SweepError("; ".join(f"{name}: {why}" for name, why in sweep.failures.items()))
    return sweep.rows()


def _run_local(
    sweep: _Sweep, todo: Sequence[int], timesteps: list[int], bar: Progress, log: Callable[[str], None]
) -> None:
    def finish(done: Done[int]) -> None:
        _finish(sweep, done, store=False)
        if done.error is None and done.value.status == "interrupted":  # train caught Ctrl-C and saved a checkpoint
            raise KeyboardInterrupt

    def job(index: int) -> Job[int]:
        name = sweep.runs[index].name
        one = functools.partial(run_one, log=lambda message: log(f"{name}: {message}"))
        return Job(index, one, (sweep.runs[index].config,), size=timesteps[index], reports=True)

    with Runner("serial") as runner:
        runner.run([job(i) for i in todo], finish, bar)


def _ray_task(config: TrainConfig, sweep_file: str, token: str, code: str, report: Report) -> RunOutcome:
    """:func:`run_one` in a Ray task, reporting its agent steps."""
    return run_one(config, report, sweep_file, token, code)


def _run_ray(sweep: _Sweep, todo: Sequence[int], timesteps: list[int], bar: Progress, address: str | None) -> None:
    runner = Runner("ray", address=address)  # all at once: Ray starts those for which it has --threads CPUs free
    try:
        runner.__enter__()
    except ConnectionError as err:
        raise TrainingError(str(err)) from None
    with runner:
        threads = max(sweep.runs[i].config.threads for i in todo)
        if address is None and threads > runner.cpus():  # (a cluster's autoscaler may add CPUs)
            raise TrainingError(f"--threads {threads}: this Ray has {runner.cpus():g} CPUs, so no run could start")
        code, sweep_file = code_fingerprint(), str(sweep.file.resolve())
        jobs = [
            Job(
                i,
                _ray_task,
                (_absolute(sweep.runs[i].config), sweep_file, sweep.token, code),
                size=timesteps[i],
                cpus=sweep.runs[i].config.threads,
                reports=True,
            )
            for i in todo
        ]
        try:  # on Ctrl-C a running train() saves a checkpoint within the grace, as ffarm train does
            runner.run(jobs, lambda done: _finish(sweep, done, store=True), bar, grace=CANCEL_GRACE)
        except BaseException:
            sweep.write()  # the statuses the interrupted runs wrote in place
            raise


def _finish(sweep: _Sweep, done: Done[int], store: bool) -> None:
    """Store a finished run (its files when ``store``: a Ray task returns them; ``sweep.json``), or record its failure."""
    if done.error is not None:
        sweep.failures[sweep.runs[done.key].name] = f"{type(done.cause).__name__}: {done.cause}"
    elif store:
        _store(sweep.runs[done.key], done.value)
    sweep.write()
