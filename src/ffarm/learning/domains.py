"""The allowed values of the SB3 hyperparameters with a known domain, checked before anything is built.

SB3 checks few of its constructor arguments, and late: ``gamma = nan`` trains until the first
gradient step turns the critic into NaN, ``batch_size = 0`` fails inside the replay buffer's
sampling. :func:`check_domains` refuses such values at once, with a message naming the key
(dotted for sub-tables, e.g. ``policy_kwargs.net_arch``) and what is allowed:

* every number anywhere in the table (ffarm's keys included) is finite;
* each key of :data:`DOMAINS` that the table sets is in its domain (for the algorithms that
  take it; a key an algorithm does not take is refused by the signature check of
  :mod:`ffarm.learning.hyperparams`).

Schedules: SB3 takes a callable for ``learning_rate`` and ``clip_range``, which a TOML file
cannot spell; here they are constants.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ffarm.checks import number
from ffarm.files import Json


class DomainError(ValueError):
    """A hyperparameter outside its domain (the message names the key and the domain)."""


@dataclass(frozen=True)
class Interval:
    """Numbers (``integer``: integers only) between ``low`` and ``high``, each end open or closed."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def contains(self, value: Any) -> bool:
        try:
            number(
                "value",
                value,
                low=self.low,
                high=self.high,
                low_open=self.low_open,
                high_open=self.high_open,
                integer=self.integer,
            )
        except ValueError:
            return False
        return True

    def describe(self) -> str:
        what = "an integer" if self.integer else "a finite number"
        if self.low == -math.inf and self.high == math.inf:
            return what
        if self.high == math.inf:
            return f"{what} {'>' if self.low_open else '>='} {self.low:g}"
        if self.low == -math.inf:
            return f"{what} {'<' if self.high_open else '<='} {self.high:g}"
        return f"{what} in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"


POSITIVE = Interval(0.0, low_open=True)
NONNEGATIVE = Interval(0.0)
UNIT_OPEN_LOW = Interval(0.0, 1.0, low_open=True)  # (0, 1]
UNIT = Interval(0.0, 1.0)  # [0, 1]
COUNT = Interval(1, integer=True)  # >= 1
NONNEGATIVE_COUNT = Interval(0, integer=True)
BOOL = "a boolean (true or false)"


def _is_ent_coef(value: Any) -> bool:
    """SAC's ``ent_coef``: a number >= 0, ``"auto"`` or ``"auto_<initial value > 0>"``."""
    if isinstance(value, str):
        if value == "auto":
            return True
        head, _, tail = value.partition("_")
        try:
            return head == "auto" and math.isfinite(float(tail)) and float(tail) > 0
        except ValueError:
            return False
    return NONNEGATIVE.contains(value)


def _is_train_freq(value: Any) -> bool:
    """Off-policy ``train_freq``: an integer >= 1, or ``[n >= 1, "step" | "episode"]``."""
    if isinstance(value, list) and len(value) == 2:
        return COUNT.contains(value[0]) and value[1] in ("step", "episode")
    return COUNT.contains(value)


def _is_layers(value: Any) -> bool:
    return isinstance(value, list) and all(COUNT.contains(v) for v in value)


def _is_net_arch(value: Any) -> bool:
    """``[64, 64]`` (shared by actor and critic) or ``{ pi = [...], vf = [...] }`` / ``{ pi = [...], qf = [...] }``."""
    if isinstance(value, dict):
        return bool(value) and set(value) <= {"pi", "vf", "qf"} and all(_is_layers(v) for v in value.values())
    return _is_layers(value)


Check = Interval | tuple[Callable[[Any], bool], str] | str  # an interval, (predicate, description), or BOOL
ALL = ("sac", "td3", "ppo")
# key: (algorithms whose constructor takes it, its domain). Dotted keys reach into sub-tables.
DOMAINS: dict[str, tuple[tuple[str, ...], Check]] = {
    "learning_rate": (ALL, POSITIVE),
    "gamma": (ALL, UNIT_OPEN_LOW),
    "tau": (("sac", "td3"), UNIT_OPEN_LOW),
    "batch_size": (ALL, COUNT),
    "buffer_size": (("sac", "td3"), COUNT),
    "learning_starts": (("sac", "td3"), NONNEGATIVE_COUNT),
    "train_freq": (("sac", "td3"), (_is_train_freq, 'an integer >= 1 or [n, "step" | "episode"]')),
    "gradient_steps": (
        ("sac", "td3"),
        (
            lambda v: COUNT.contains(v) or (v == -1 and not isinstance(v, bool)),
            "an integer >= 1, or -1 (as many as environment steps)",
        ),
    ),
    "target_update_interval": (("sac",), COUNT),
    "ent_coef": (("sac", "ppo"), (_is_ent_coef, 'a finite number >= 0, "auto" or "auto_<initial value>"')),
    "target_entropy": (("sac",), (lambda v: v == "auto" or Interval().contains(v), 'a finite number or "auto"')),
    "policy_delay": (("td3",), COUNT),
    "target_policy_noise": (("td3",), NONNEGATIVE),
    "target_noise_clip": (("td3",), NONNEGATIVE),
    "n_steps": (ALL, COUNT),  # PPO: rollout length; SAC, TD3: n-step returns
    "n_epochs": (("ppo",), COUNT),
    "gae_lambda": (("ppo",), UNIT),
    "clip_range": (("ppo",), POSITIVE),
    "clip_range_vf": (("ppo",), POSITIVE),
    "vf_coef": (("ppo",), NONNEGATIVE),
    "max_grad_norm": (("ppo",), POSITIVE),
    "target_kl": (("ppo",), POSITIVE),
    "sde_sample_freq": (ALL, Interval(-1, integer=True)),
    "stats_window_size": (ALL, COUNT),
    "use_sde": (("sac", "ppo"), BOOL),
    "use_sde_at_warmup": (("sac",), BOOL),
    "normalize_advantage": (("ppo",), BOOL),
    "optimize_memory_usage": (("sac", "td3"), BOOL),
    "policy": (ALL, (lambda v: v == "MlpPolicy", '"MlpPolicy" (the training environments observe a flat vector)')),
    "policy_kwargs.net_arch": (
        ALL,
        (
            _is_net_arch,
            "a list of layer widths >= 1, e.g. [128, 128], or { pi = [...], vf = [...] } ({ pi, qf } off-policy)",
        ),
    ),
    "policy_kwargs.n_critics": (("sac", "td3"), COUNT),
    "policy_kwargs.log_std_init": (ALL, Interval()),
    "policy_kwargs.ortho_init": (("ppo",), BOOL),
    "policy_kwargs.share_features_extractor": (ALL, BOOL),
}
# PPO's narrower domains: batch_size > 1 (SB3's advantage normalization), ent_coef a plain number.
PPO_DOMAINS: dict[str, Check] = {"batch_size": Interval(2, integer=True), "ent_coef": NONNEGATIVE}


def _allowed(check: Check) -> tuple[Callable[[Any], bool], str]:
    if isinstance(check, Interval):
        return check.contains, check.describe()
    if check == BOOL:
        return (lambda v: isinstance(v, bool)), BOOL
    return check  # type: ignore[return-value]


def _non_finite(value: Any, key: str) -> str | None:
    """The dotted key of the first NaN or infinite number inside ``value``, if any."""
    if isinstance(value, float) and not math.isfinite(value):
        return key
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for sub, item in items:
        found = _non_finite(item, f"{key}.{sub}" if isinstance(value, dict) else f"{key}[{sub}]")
        if found:
            return found
    return None


def _lookup(table: Json, dotted: str) -> tuple[bool, Any]:
    node: Any = table
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def check_domains(algo: str, table: Json) -> None:
    """Raise :class:`DomainError` for a key of :data:`DOMAINS` (PPO: :data:`PPO_DOMAINS`) outside
    its domain, or a non-finite number anywhere in ``table``."""
    for key, (algorithms, check) in DOMAINS.items():
        present, value = _lookup(table, key)
        if not present or algo not in algorithms:
            continue
        if algo == "ppo":
            check = PPO_DOMAINS.get(key, check)
        accepts, allowed = _allowed(check)
        if not accepts(value):
            raise DomainError(f"hyperparameter {key} must be {allowed}, got {value!r}")
    for key, value in table.items():
        found = _non_finite(value, key)
        if found:
            raise DomainError(f"hyperparameter {found} must be finite, got {_value_at(table, found)!r}")


def _value_at(table: Json, found: str) -> Any:
    """The value at a key path of :func:`_non_finite` (``a.b[2]``)."""
    node: Any = table
    for part in found.replace("[", ".[").split("."):
        node = node[int(part[1:-1])] if part.startswith("[") else node[part]
    return node
