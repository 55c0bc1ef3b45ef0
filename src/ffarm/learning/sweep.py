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

``backend="local"`` runs the runs one after the other in this process; ``backend="ray"`` runs
each as one Ray task of ``--threads`` CPUs (:func:`ffarm.cluster.ray_session`: a local Ray,
or the cluster at ``address``). One progress bar counts the agent steps of the whole sweep.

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
within :data:`CANCEL_GRACE`, after which its worker is killed (:meth:`ffarm.cluster.RayTasks.cancel`;
the run then resumes from its previous checkpoint, every checkpoint being written atomically).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
import socket
import sys
import tempfile
import time
import tomllib
import uuid
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from ffarm.cluster import Done, RayTasks, check_backend, ray_session
from ffarm.files import Json, atomic_write, json_bytes, lock_folder, toml_value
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


def _ray_task(index: int, config: TrainConfig, queue: Any, sweep_file: str, token: str, code: str) -> RunOutcome:
    """:func:`run_one` in a Ray task, reporting ``(run index, agent steps)`` to ``queue``."""
    return run_one(config, lambda steps: queue.put_nowait((index, steps)), sweep_file, token, code)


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


def _state(run: SweepRun) -> str:
    """``"finished"``, ``"other"`` (its folder holds a run of another command) or ``"todo"``, as the driver's disk says."""
    meta = _metadata(run)
    if meta is None:
        return "todo"
    if meta.get("command") != run.config.command:
        return "other"
    return "finished" if meta.get("status") == "finished" and (Path(run.config.out) / "model.zip").is_file() else "todo"


def _store(run: SweepRun, outcome: RunOutcome) -> None:
    """Write a run's returned files into its folder (``metadata.json`` last: it marks the run finished),
    leaving those already there with the same bytes (a task that trained in place)."""
    for name in sorted(outcome.files, key=lambda name: name == "metadata.json"):
        path, data = Path(run.config.out) / name, outcome.files[name]
        if not (path.is_file() and path.read_bytes() == data):
            atomic_write(path, data)


class _Sweep:
    """The driver's bookkeeping: the progress bar over every run's agent steps, and ``sweep.json``."""

    def __init__(
        self,
        runs: Sequence[SweepRun],
        timesteps: list[int],
        todo: Sequence[int],
        out: Path,
        command: str,
        progress: bool,
    ) -> None:
        self.runs, self.timesteps, self.file, self.command = runs, timesteps, out / SWEEP_FILE, command
        self.token = uuid.uuid4().hex  # tells a task whether its node sees this folder
        self.steps = [0 if i in todo else t for i, t in enumerate(timesteps)]
        self.failures: dict[str, str] = {}
        self.bar = tqdm(
            total=sum(timesteps),
            initial=sum(self.steps),
            disable=not progress,
            unit="step",
            desc="ffarm train sweep",
            file=sys.stderr,
            dynamic_ncols=True,
        )
        self.write()

    def advance(self, index: int, steps: int) -> None:
        self.steps[index] = min(steps, self.timesteps[index])
        self.bar.n = sum(self.steps)
        self.bar.update(0)

    def done(self, index: int, outcome: RunOutcome | None, failure: str | None = None) -> None:
        if failure is not None:
            self.failures[self.runs[index].name] = failure
        elif outcome is not None and outcome.status == "finished":
            self.advance(index, self.timesteps[index])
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
    states = [_state(run) for run in runs]
    other = [run.name for run, state in zip(runs, states) if state == "other" and not run.config.overwrite]
    if other:
        raise TrainingError(
            f"--out {out}: {', '.join(other)} hold(s) a run of another command (see its metadata.json): "
            "give a new --out, or --overwrite to restart every run"
        )
    todo = [i for i, (run, state) in enumerate(zip(runs, states)) if run.config.overwrite or state != "finished"]
    log(
        f"ffarm train: a sweep of {len(runs)} run(s): {len(runs) - len(todo)} finished already, "
        f"{len(todo)} to run ({backend})"
    )
    with lock_folder(Path(out), "ffarm train"):  # one sweep per folder: FolderError names the one running
        sweep = _Sweep(runs, timesteps, todo, Path(out), command, progress)
        try:
            if backend == "local":
                _run_local(sweep, todo, log)
            elif todo:
                _run_ray(sweep, todo, address)
        finally:
            sweep.bar.close()
    if sweep.failures:
        raise SweepError("; ".join(f"{name}: {why}" for name, why in sweep.failures.items()))
    return sweep.rows()


def _run_local(sweep: _Sweep, todo: Sequence[int], log: Callable[[str], None]) -> None:
    for index in todo:
        run = sweep.runs[index]
        try:
            outcome = run_one(
                run.config,
                lambda steps, i=index: sweep.advance(i, steps),
                log=lambda message, name=run.name: log(f"{name}: {message}"),
            )
        except Exception as err:
            sweep.done(index, None, f"{type(err).__name__}: {err}")
            continue
        sweep.done(index, outcome)
        if outcome.status == "interrupted":  # train caught Ctrl-C and saved a checkpoint
            raise KeyboardInterrupt


def _run_ray(sweep: _Sweep, todo: Sequence[int], address: str | None) -> None:
    with ExitStack() as stack:
        try:
            ray = stack.enter_context(ray_session(address))
        except ConnectionError as err:
            raise TrainingError(str(err)) from None
        from ray.util.queue import Queue

        threads, cpus = max(sweep.runs[i].config.threads for i in todo), ray.cluster_resources().get("CPU", 0)
        if address is None and threads > cpus:  # (a cluster's autoscaler may add CPUs)
            raise TrainingError(f"--threads {threads}: this Ray has {cpus:g} CPUs, so no run could start")
        queue = Queue(actor_options={"num_cpus": 0})
        stack.callback(queue.shutdown)
        remote, code, sweep_file = ray.remote(_ray_task), code_fingerprint(), str(sweep.file.resolve())
        running: RayTasks[int] = RayTasks(ray)  # all at once: Ray starts those for which it has --threads CPUs free

        def submit(index: int) -> Any:
            config = _absolute(sweep.runs[index].config)
            return remote.options(num_cpus=config.threads).remote(index, config, queue, sweep_file, sweep.token, code)

        def report() -> None:
            for index, steps in queue.get_nowait_batch(queue.qsize()):
                sweep.advance(index, steps)

        try:
            for done in running.as_completed(todo, submit, REPORT_INTERVAL, report):
                _finish(sweep, done)
        except BaseException:
            for done in running.cancel(CANCEL_GRACE):  # a running train() saves a checkpoint, as on Ctrl-C
                if done.error is None:
                    _finish(sweep, done)
            sweep.write()  # the statuses the interrupted runs wrote in place
            raise


def _finish(sweep: _Sweep, done: Done[int]) -> None:
    """Store a finished task's run (its files, ``sweep.json``), or record its failure."""
    if done.error is not None:
        cause = getattr(done.error, "cause", None) or done.error
        sweep.done(done.key, None, f"{type(cause).__name__}: {cause}")
    else:
        _store(sweep.runs[done.key], done.value)
        sweep.done(done.key, done.value)
