"""A study's storage: Optuna's RDB storage in ``DIR/study.db``, opened, checked and resumed.

SQLite in WAL mode (keep ``DIR`` on a local disk), the single source of truth of ``ffarm tune``:
every trial is committed when it is asked and when it is told. Opening checks the file (an empty
or unreadable one is refused, saying how to recover), refuses a study whose identity (search
space, objective, sampler: :func:`ffarm.tuning.study.identity`) differs from the command's,
enqueues trial 0 (the config itself) in a new study, and marks a trial a killed run left RUNNING
as FAIL, asking its parameters again first (:mod:`ffarm.tuning.study`, "Resuming").
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from contextlib import closing
from pathlib import Path
from typing import cast

import optuna
from optuna.trial import FrozenTrial, TrialState

from ffarm.evaluation.errors import UsageError
from ffarm.files import Json
from ffarm.scoring.store import code_fingerprint
from ffarm.tuning import report
from ffarm.tuning.subject import Subject

STUDY_FILE, STUDY_NAME = "study.db", "ffarm-tune"


def open_study(out: Path, subject: Subject, ident: Json, log: Callable[[str], None]) -> optuna.Study:
    """The study in ``out/study.db``: new (trial 0, the config, enqueued) or resumed (module docstring)."""
    path = out / STUDY_FILE
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if path.is_file() and path.stat().st_size == 0 and (out / report.SUMMARY_FILE).is_file():
        raise UsageError(
            f"--out {out}: {path} is empty, but {report.SUMMARY_FILE} says a study ran here; restore "
            "study.db from a copy, or --overwrite to start afresh"
        )
    try:
        # persistent: a commit then syncs once, not three times (4x faster here)
        with closing(sqlite3.connect(path)) as db:
            db.execute("PRAGMA journal_mode=WAL")
            check = db.execute("PRAGMA quick_check").fetchall()
            if check != [("ok",)]:
                raise sqlite3.DatabaseError(check[0][0])
    except sqlite3.DatabaseError as err:
        raise UsageError(
            f"--out {out}: {path} is not a readable SQLite study ({err}): truncated or not ffarm tune's; "
            "restore it from a copy, or --overwrite to start afresh"
        ) from None
    study = optuna.create_study(
        storage=f"sqlite:///{path}", study_name=STUDY_NAME, direction="minimize", load_if_exists=True
    )
    stored = study.user_attrs.get("identity")
    if stored is None and study.trials:
        raise UsageError(
            f"--out {out}: {path} holds a study ffarm tune did not start; use another --out, or --overwrite"
        )
    if stored is not None and stored != ident:
        changed = sorted(key for key in ident.keys() | stored.keys() if ident.get(key) != stored.get(key))
        raise UsageError(
            f"--out {out} holds a study whose {', '.join(changed)} differ from this command's: its trials "
            "do not apply; use another --out, or --overwrite to start afresh"
        )
    if stored is None:
        study.set_user_attr("identity", ident)
        study.set_user_attr("code", code_fingerprint())
    elif study.user_attrs.get("code") != code_fingerprint():
        log("note: ffarm's code changed since this study began; its earlier trials were run with the old code")
    if not study.trials:
        study.enqueue_trial(subject.defaults(), user_attrs={"untuned": True})
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(trial.number, state=TrialState.FAIL)  # left by a killed or interrupted run
        # An enqueued trial's parameters are its fixed ones. A sampled trial killed while it was being asked holds
        # only some of them: it is not enqueued, and its slot's seeded sampler asks the same parameters again.
        params = trial.system_attrs.get("fixed_params", trial.params)
        if set(params) >= set(subject.space):
            study.enqueue_trial(params, user_attrs={"retry_of": trial.number, **_untuned(trial)})
        log(f"trial {trial.number} did not finish in an earlier run; asking its parameters again")
    subject.opened(out, study)
    return study


def _untuned(trial: FrozenTrial) -> Json:
    return {"untuned": True} if trial.user_attrs.get("untuned") else {}


def complete_trials(study: optuna.Study) -> list[FrozenTrial]:
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def best_trial(study: optuna.Study, log: Callable[[str], None] = lambda message: None) -> FrozenTrial:
    """The best feasible trial (no failed episode, within the energy budget: Optuna's constrained
    ``best_trial``), else the best of all."""
    try:
        return study.best_trial
    except ValueError:
        log(
            "warning: every trial has failed episodes or is over the energy budget on the training seeds; "
            "the best of them is kept"
        )
        return min(complete_trials(study), key=lambda t: cast(float, t.value))  # a complete trial has its value
