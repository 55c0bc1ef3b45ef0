"""``ffarm train``'s run: residual RL on top of the DSC (or RL from scratch) with
Stable-Baselines3 -- the training loop, resuming, and the files it writes.

::

    ffarm train --algo sac --scenario uncertain --timesteps 60000 --seed 0 --out runs/residual-sac

trains a residual policy (:class:`ffarm.learning.residual.ResidualWrapper` on the ``dsc`` base; the
shipped table shifts the DSC's velocity reference, ``residual_target = "voltage"`` adds a
voltage instead) and writes to ``--out``:

* ``model.zip``: the final SB3 model; ``policy.toml``: how ``ffarm score`` loads it (the
  folder is a scorable policy: ``ffarm score --policies DIR``);
* ``metadata.json``: the command, seeds, wall time, hyperparameters, versions and the final
  evaluation; ``evaluations.json``: every periodic evaluation and the base controller alone
  on the same episodes (:mod:`ffarm.learning.callbacks`); ``training_curve.png``: evaluation
  ``p_pos`` and energy against timesteps, with that reference.

Bulky files go to ``--work-dir`` (default ``DIR/work``): checkpoints with their replay
buffers (``--resume`` restarts from the newest that loads), the best model of the periodic
evaluations, Monitor logs and, when ``tensorboard`` is installed, TensorBoard logs (or in
``--tensorboard DIR``): SB3's scalars (``rollout/``, ``train/``, ``time/``) and each
evaluation's ``eval/mean_reward``, ``eval/p_pos``, ``eval/energy``, ``eval/failure_rate``,
``eval/p_pos_ratio`` and ``eval/energy_ratio`` (over the base alone on the same episodes,
:func:`ffarm.learning.callbacks.ratios`); ``tensorboard --logdir DIR`` shows them.

``--out`` must be a new or empty folder: ``--resume`` continues the run in it, ``--overwrite``
replaces the files ``ffarm train`` wrote there (:func:`prepare_out`); anything else (a
README, score results) would describe another model.

``--base none`` trains from scratch: the agent's action is the whole normalized voltage and
its observation the flat view of :class:`ffarm.environments.wrappers.FlatObservation`.

The hyperparameters and seeds are described in :mod:`ffarm.learning.hyperparams`, the
environments in :mod:`ffarm.learning.envs`, and what ffarm changes in SB3's algorithms (zeroed
residual, warm-up, actor burn-in) in :mod:`ffarm.learning.algorithms`.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import re
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.files import BOOKKEEPING, Json, Kwargs, atomic_write, data_dir, json_bytes, listing, toml_value
from ffarm.learning.algorithms import build_model, load_model
from ffarm.learning.callbacks import (
    AtomicCheckpointCallback,
    EvaluationCallback,
    Evaluations,
    base_build,
    evaluate,
    model_build,
    save_model,
)
from ffarm.learning.envs import policy_wrappers, training_vec
from ffarm.learning.hyperparams import (
    EVAL_SEED,
    HYPERPARAMS_FILE,
    OFF_POLICY,
    RESUME_SEED_FLOOR,
    Plan,
    TrainConfig,
    TrainingError,
    make_plan,
)

EPISODE_LOG = "evaluations.json"
# what train writes to --out
OUT_FILES = ("model.zip", "policy.toml", "metadata.json", EPISODE_LOG, "training_curve.png")
WORK_ENTRIES = ("checkpoints", "best_model.zip", "monitor", "tensorboard")  # and to the work folder


@dataclass
class TrainResult:
    model_path: Path
    timesteps: int
    wall_time: float  # s, over every segment of the run
    metadata: Json


def policy_toml(plan: Plan, description: str) -> str:
    """The ``policy.toml`` that makes the output folder a policy ``ffarm score`` loads."""
    lines = [
        f"description = {toml_value(description)}",
        'loader = "sb3"',
        'model = "model.zip"',
        f"algorithm = {toml_value(plan.config.algo.upper())}",
    ]
    for target, kwargs in policy_wrappers(plan):
        lines += ["", "[[wrappers]]", f"target = {toml_value(target)}", f"kwargs = {toml_value(kwargs)}"]
    return "\n".join(lines) + "\n"


def _description(plan: Plan) -> str:
    from ffarm.learning.residual import UNITS

    config = plan.config
    if not config.residual:
        what = f"{config.algo.upper()} from scratch (no base controller)"
    else:
        assert plan.residual_kwargs is not None  # set for a residual run
        target = plan.residual_kwargs["target"]
        what = (
            f"{config.algo.upper()} {target} residual on the '{config.base}' baseline, scale "
            f"{plan.residual_scale:g} {UNITS[target]}"
        )
    return f"{what}; trained on '{plan.scenario.name}' with ffarm train (see metadata.json)"


def base_fingerprint(base: str | None) -> str | None:
    """Hash of the controllers' code and the base's configuration (to tell whether it changed since training)."""
    if base is None:
        return None
    import ffarm.control

    digest = hashlib.sha256()
    for source in sorted(Path(ffarm.control.__file__).parent.glob("*.py")):
        digest.update(source.read_bytes())
    config = data_dir("baselines") / f"{base}.toml"
    if config.is_file():
        digest.update(config.read_bytes())
    return digest.hexdigest()


def checkpoints(directory: Path, off_policy: bool) -> list[tuple[Path, Path | None, int]]:
    """``(model, replay buffer, timesteps)`` of every complete checkpoint in ``directory``, newest first."""
    found = []  # model files are written last, so a listed model is complete
    for path in directory.glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if not match:
            continue
        steps = int(match[1])
        buffer = directory / f"model_replay_buffer_{steps}_steps.pkl"
        if off_policy and not buffer.is_file():
            continue
        found.append((steps, path, buffer if off_policy else None))
    return [(path, buffer, steps) for steps, path, buffer in sorted(found, reverse=True)]


def latest_checkpoint(directory: Path, off_policy: bool) -> tuple[Path, Path | None, int] | None:
    """``(model, replay buffer, timesteps)`` of the newest complete checkpoint in ``directory``."""
    found = checkpoints(directory, off_policy)
    return found[0] if found else None


def load_checkpoint(
    plan: Plan, directory: Path, env: Any, tensorboard_log: str | None, log: Callable[[str], None]
) -> tuple[Any, int] | None:
    """``(model, timesteps)`` of the newest checkpoint in ``directory`` that loads (its replay
    buffer too, off-policy), or None when there is none. A checkpoint that does not load (a
    truncated zip, a corrupt buffer) is logged and the previous one tried, so that a file
    damaged after it was written costs one checkpoint interval, not the run; when none loads,
    :class:`TrainingError` lists why."""
    found = checkpoints(directory, plan.config.algo in OFF_POLICY)
    failures = []
    for path, buffer, steps in found:
        try:
            model = load_model(plan, path, env, tensorboard_log)
            if buffer is not None:
                model.load_replay_buffer(buffer)
        except Exception as err:
            reason = f"{type(err).__name__}: {err}"
            failures.append(f"{path.name} ({reason})")
            log(f"ffarm train: --resume: {path.name} does not load ({reason}); trying the previous checkpoint")
            continue
        return model, steps
    if failures:
        raise TrainingError(
            f"--resume: no checkpoint in {directory} loads: {'; '.join(failures)}; "
            "rerun with --overwrite to start afresh"
        )
    return None


def prepare_out(config: TrainConfig, log: Callable[[str], None]) -> None:
    """Refuse an ``--out`` folder that holds anything (another run's model, README or results)
    unless ``--resume`` continues the run in it, or ``--overwrite`` first removes what
    ``ffarm train`` writes there (:data:`OUT_FILES`, and :data:`WORK_ENTRIES` of the work folder),
    keeping, and naming, any other file. A fresh run also refuses a work folder with another
    run's checkpoints, which a later ``--resume`` would pick up."""
    out, work = Path(config.out), config.work
    if out.exists() and not out.is_dir():
        raise TrainingError(f"--out {out} is a file; give a folder")
    if config.resume and config.overwrite:
        raise TrainingError("--resume continues the run in --out and --overwrite replaces it: give one of them")
    if config.resume:
        return
    present = sorted(p.name for p in out.iterdir() if p.name not in BOOKKEEPING) if out.is_dir() else []
    stale = sorted(p.name for p in (work / "checkpoints").iterdir()) if (work / "checkpoints").is_dir() else []
    if not config.overwrite:
        if present:
            raise TrainingError(
                f"--out {out} is not empty ({listing(present)}): give a new folder, --resume to "
                "continue the run in it, or --overwrite to replace the files ffarm train wrote there"
            )
        if stale:
            raise TrainingError(
                f"--work-dir {work} holds another run's checkpoints ({listing(stale)}): give a new "
                "folder, --resume to continue that run, or --overwrite to remove them"
            )
        return
    removed = []
    for path in [out / name for name in OUT_FILES] + [work / name for name in WORK_ENTRIES]:
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        else:
            continue
        removed.append(str(path.relative_to(out)) if path.is_relative_to(out) else str(path))
    if work.is_dir() and work.is_relative_to(out) and not any(work.iterdir()):
        work.rmdir()
    kept = sorted(p.name for p in out.iterdir() if p.name not in BOOKKEEPING) if out.is_dir() else []
    if removed or kept:
        log(
            f"ffarm train: --overwrite: removed {listing(removed) or 'nothing'} from {out}"
            + (
                f"; kept {listing(kept)} (not written by ffarm train: check that it still describes this run)"
                if kept
                else ""
            )
        )


def reference_evaluation(plan: Plan) -> Json:
    """The base controller alone (``dsc`` for a scratch agent) on the evaluation episodes."""
    base = plan.config.base or "dsc"
    base_kwargs = (plan.residual_kwargs or {}).get("base_kwargs", {})
    return {"policy": base, **evaluate(base_build(base, base_kwargs), eval_env_kwargs(plan), plan.eval_seeds)}


def eval_env_kwargs(plan: Plan) -> Kwargs:
    """The evaluation environment's arguments: the scenario's, with the training reward weights."""
    return {**plan.scenario.kwargs, **plan.eval_env_kwargs}


def _tensorboard_dir(config: TrainConfig) -> str | None:
    """Where SB3 writes TensorBoard logs: ``--tensorboard`` (which needs tensorboard), else
    ``WORK/tensorboard`` when tensorboard is installed, else nowhere."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        if config.tensorboard is not None:
            raise TrainingError(
                "--tensorboard needs the tensorboard package; install it with pip install 'ffarm[data]'"
            ) from None
        return None
    return config.tensorboard or str(config.work / "tensorboard")


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    from ffarm import __version__

    return {
        "ffarm": __version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def train(config: TrainConfig, log: Callable[[str], None] = print, extra_callbacks: Sequence[Any] = ()) -> TrainResult:
    """Train (or resume) the run described by ``config``; write the model, policy file, metadata and curve.

    ``extra_callbacks``: more SB3 callbacks for ``learn`` (e.g. a sweep's progress report, :mod:`ffarm.learning.sweep`)."""
    import torch

    started = time.perf_counter()  # wall time of this segment: setup, reference, training, evaluations, files
    plan = make_plan(config)
    prepare_out(config, log)
    torch.set_num_threads(config.threads)
    out, work = Path(config.out), config.work
    out.mkdir(parents=True, exist_ok=True)
    (work / "checkpoints").mkdir(parents=True, exist_ok=True)
    meta_path, history_path = out / "metadata.json", out / EPISODE_LOG
    previous = json.loads(meta_path.read_text()) if config.resume and meta_path.is_file() else {}
    history = json.loads(history_path.read_text()) if config.resume and history_path.is_file() else {}

    tb = _tensorboard_dir(config)
    train_env = training_vec(plan, work / "monitor")
    try:
        loaded = load_checkpoint(plan, work / "checkpoints", train_env, tb, log) if config.resume else None
    except TrainingError:
        train_env.close()
        raise
    if config.resume and loaded is None:
        log(f"ffarm train: --resume: no checkpoint in {work / 'checkpoints'}; starting afresh")
    if loaded is None:
        model = build_model(plan, train_env, tb)
        start_steps = 0
    else:
        model, start_steps = loaded
        seed = (
            int(np.random.SeedSequence([plan.sb3_seed, start_steps]).generate_state(1)[0]) % 2**30 + RESUME_SEED_FLOOR
        )
        model.set_random_seed(seed)
        log(f"ffarm train: resuming from model_{start_steps}_steps.zip at timestep {model.num_timesteps}")
    # A residual agent's first evaluation (zero residual) is the base alone: it becomes the
    # reference; a scratch agent's reference is run separately.
    env_kwargs, chain = eval_env_kwargs(plan), policy_wrappers(plan)
    evaluations = Evaluations(
        lambda agent: evaluate(model_build(agent, chain), env_kwargs, plan.eval_seeds),
        history_path,
        work / "best_model.zip",
        history=[h for h in history.get("evaluations", []) if h["timesteps"] <= start_steps],
        reference=history.get("reference") or (None if config.residual else reference_evaluation(plan)),
        base_name=config.base or "dsc",
    )
    # Callbacks count calls, one per step of all n_envs environments.
    checkpoints = AtomicCheckpointCallback(
        max(plan.checkpoint_freq // plan.n_envs, 1), work / "checkpoints", save_replay_buffer=config.algo in OFF_POLICY
    )
    callbacks = [EvaluationCallback(evaluations, max(plan.eval_freq // plan.n_envs, 1)), checkpoints, *extra_callbacks]
    status = "finished"
    try:
        if plan.timesteps > start_steps:
            model.learn(
                plan.timesteps - start_steps,
                callback=callbacks,
                reset_num_timesteps=start_steps == 0,
                progress_bar=config.progress,
                tb_log_name=f"{config.algo}_{config.seed}",
            )
    except KeyboardInterrupt:
        status = "interrupted"
        checkpoints.save_now(model)
        log(f"ffarm train: interrupted at timestep {model.num_timesteps}; checkpoint saved, rerun with --resume")
    finally:
        train_env.close()
    segments: list[dict[str, Any]] = [
        *previous.get("segments", []),
        {"from_timestep": start_steps, "to_timestep": int(model.num_timesteps), "wall_time_s": None, "status": status},
    ]
    if status == "finished":
        if not evaluations.history or evaluations.history[-1]["timesteps"] != model.num_timesteps:
            evaluations.evaluate(model)  # the final model's evaluation
        save_model(model, out / "model.zip")
        atomic_write(out / "policy.toml", policy_toml(plan, _description(plan)))
    segments[-1]["wall_time_s"] = time.perf_counter() - started
    metadata: dict[str, Any] = {
        "command": config.command or None,
        "status": status,
        "algorithm": config.algo.upper(),
        "mode": "residual" if config.residual else "scratch",
        "base": config.base,
        "base_fingerprint": base_fingerprint(config.base),
        "scenario": plan.scenario.name,
        "seed": config.seed,
        "seeds": {
            "sb3": plan.sb3_seed,
            "training_envs": [plan.sb3_seed + i for i in range(plan.n_envs)],
            "evaluation_episodes": plan.eval_seeds,
            "note": "training environments are seeded once and continue their own random streams; evaluation "
            f"episode j is reset with seed {EVAL_SEED} + j; ffarm score uses seeds 0..N-1, never used here",
        },
        "timesteps": int(model.num_timesteps),
        "wall_time_s": float(sum(s["wall_time_s"] for s in segments)),
        "segments": segments,
        "threads": config.threads,
        "n_envs": plan.n_envs,
        "vec_env": plan.vec_env,
        "residual_wrapper": plan.residual_kwargs,
        "action_repeat": plan.action_repeat,
        "train_env_kwargs": plan.train_env_kwargs,
        "eval_env_kwargs": plan.eval_env_kwargs,
        "hyperparams": plan.hyperparams,
        "hyperparams_file": str(config.hyperparams or f"baselines/{HYPERPARAMS_FILE}"),
        "reference": evaluations.reference,
        "final_evaluation": evaluations.history[-1] if evaluations.history else None,
        "versions": _versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "finished_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    atomic_write(meta_path, json_bytes(metadata))
    if status == "finished":
        try:
            plot_training_curve(
                history_path,
                out / "training_curve.png",
                title=f"{config.algo.upper()} {metadata['mode']} on {plan.scenario.name}, seed {config.seed}",
            )
        except ImportError as err:
            log(f"ffarm train: no training curve ({err}); install matplotlib")
    return TrainResult(out / "model.zip", int(model.num_timesteps), metadata["wall_time_s"], metadata)


def plot_training_curve(history_file: Path, png: Path, title: str = "") -> None:
    """Evaluation ``p_pos`` and energy (mean and range over the episodes) against timesteps, and
    the base controller alone on the same episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(Path(history_file).read_text())
    runs = sorted(data["evaluations"], key=lambda h: h["timesteps"])
    steps = np.array([h["timesteps"] for h in runs])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((axes[0], "p_pos", "p_pos (m s)"), (axes[1], "energy", "energy (V² s)")):
        values = [np.asarray(h[key], dtype=float) for h in runs]
        ax.plot(steps, [v.mean() for v in values], "o-", ms=3, label="agent (mean)")
        ax.fill_between(
            steps, [v.min() for v in values], [v.max() for v in values], alpha=0.2, lw=0, label="agent (range)"
        )
        if data.get("reference"):
            ref = np.asarray(data["reference"][key], dtype=float)
            ax.axhline(ref.mean(), color="k", ls="--", lw=1, label=f"{data['reference']['policy']} alone")
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
        ax.set_xlabel("timesteps")
        ax.set_ylabel(label)
        if key == "energy":  # a diverging or chattering episode costs orders of magnitude more energy
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title + f" (evaluation: {len(runs[0]['p_pos']) if runs else 0} held-out episodes)", fontsize=10)
    fig.tight_layout()
    atomic_write(png, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
