"""Sweep configuration: a frozen, typed `SweepConfig` (CleanRL style), YAML overrides, `--set`.

    cfg = load_sweep("configs/quick.yaml", sets=["n_runs=4", "ppo.n_envs=8"])
    save_resolved(cfg, "results/quick/config.yaml")   # every field, defaults included

YAML files in `configs/` only override the defaults below; nested `ppo:` keys are `PPOConfig`
fields and `env_overrides:` keys are `mjx_env.task.TaskConfig` fields. Everything is checked
here, before any JAX compile: an unknown key, a wrong type or an impossible value raises a
`SweepConfigError` naming the key and what is allowed.

Runs of one sweep (in the same jitted programs) share the env and every shape, but may differ in
arrays: per-run learning rates and entropy coefficients (`PPOHParams`), and per-run
domain-randomization ranges (`pitch_ranges_m_per_rad`, `friction_ranges_nm`,
`grip_torque_ranges_nm`, `servo_kp_scale_ranges`, `latency_steps_ranges`) and noise stds
(`action_noise_stds`, `obs_noise_stds`), which `run_dr_ranges` resolves into keyword arguments of
the env's `dr_params`; the farm passes the result to every `env.reset` of that run. Without them
every run uses `env_overrides`' ranges.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from bottlefarm.common import kinds
from bottlefarm.common.errors import UserError, describe_yaml_error
from bottlefarm.mjx_env.task import ENV_NAMES  # the env names, without importing JAX
from bottlefarm.train.config import PPOConfig, PPOHParams
from bottlefarm.train.keyvalue import load_yaml


class SweepConfigError(UserError, ValueError):
    """A sweep config that cannot run (a missing or unreadable file, YAML that does not parse, a
    wrong key or value); the message names the file or key and what is allowed."""


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """One sweep: `n_runs` PPO runs of one env, trained together in the same jitted programs."""

    name: str = "sweep"
    """Sweep name; results go to `results/<name>/` unless `out` is set."""
    env: str = "unscrew"
    """Env name for `mjx_env.make`: 'unscrew' (no bottle, the paper's) or 'unscrew_thread'."""
    env_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """`mjx_env.task.TaskConfig` fields (mode, DR ranges, max_episode_steps, ...)."""
    n_runs: int = 4
    """Independent PPO runs (seeds) in the sweep."""
    seed: int = 0
    """Base seed; run i starts from `jax.random.fold_in(PRNGKey(seed), i)`, whatever n_runs."""
    total_timesteps: int = 100_000
    """Env steps per run (the paper's 100k), at least one update (ppo.n_envs * ppo.n_steps);
    rounded up to whole updates, as SB3 does."""
    chunk_updates: int = 7
    """PPO updates per chunk; metrics and checkpoints reach disk after each chunk."""
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    """PPO settings (SB3 defaults with the paper's lr 1e-3 and gamma 0.99)."""
    learning_rates: tuple[float, ...] | None = None
    """Per-run Adam step sizes (length n_runs); None: every run uses ppo.learning_rate."""
    ent_coefs: tuple[float, ...] | None = None
    """Per-run entropy coefficients (length n_runs); None: every run uses ppo.ent_coef."""
    pitch_ranges_m_per_rad: tuple[tuple[float, float], ...] | None = None
    """Per-run thread pitch DR ranges [[low, high], ...] (length n_runs, 0 < low <= high);
    None: every run uses env_overrides' pitch_range_m_per_rad. Inert on 'unscrew' (no thread)."""
    friction_ranges_nm: tuple[tuple[float, float], ...] | None = None
    """Per-run cap friction DR ranges [[low, high], ...] (length n_runs, 0 <= low <= high);
    None: every run uses env_overrides' friction_range_nm. Inert on 'unscrew' (no thread)."""
    grip_torque_ranges_nm: tuple[tuple[float, float], ...] | None = None
    """Per-run DR ranges of the torque the right gripper's hold on the cap transmits before the
    cap slips [[low, high], ...] (N*m, 0 < low <= high); None: env_overrides'
    grip_torque_range_nm. Inert on 'unscrew' (no cap)."""
    servo_kp_scale_ranges: tuple[tuple[float, float], ...] | None = None
    """Per-run DR ranges of the arm servos' kp factor [[low, high], ...] (0 < low <= high <= 10);
    None: env_overrides' servo_kp_scale_range. The env is built randomizing the servos over the
    runs' union when env_overrides does not already."""
    latency_steps_ranges: tuple[tuple[int, int], ...] | None = None
    """Per-run actuation latency ranges in whole control steps [[low, high], ...] (0 <= low <=
    high <= 2); None: env_overrides' latency_steps_range."""
    action_noise_stds: tuple[float, ...] | None = None
    """Per-run Gaussian action noise stds (action units, >= 0); None: env_overrides' action_noise_std."""
    obs_noise_stds: tuple[float, ...] | None = None
    """Per-run Gaussian observation noise stds (>= 0); None: env_overrides' obs_noise."""
    out: str = ""
    """Output folder; empty means `results/<name>`."""

    def __post_init__(self) -> None:
        for name in _PER_RUN_LISTS:  # YAML's (and a Python caller's) lists as tuples
            value = getattr(self, name)
            if isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
                object.__setattr__(self, name, value)
        _check_sweep(self)

    @property
    def n_updates(self) -> int:
        """PPO updates per run: ceil(total_timesteps / samples per update), SB3's loop count."""
        return math.ceil(self.total_timesteps / self.ppo.samples_per_update)

    @property
    def n_chunks(self) -> int:
        """Chunks per run (the last may be shorter)."""
        return math.ceil(self.n_updates / self.chunk_updates)

    def chunk_sizes(self, updates_done: int = 0) -> list[int]:
        """Updates in each chunk still to run after `updates_done` (the last may be shorter)."""
        return [min(self.chunk_updates, self.n_updates - i)
                for i in range(updates_done, self.n_updates, self.chunk_updates)]

    @property
    def out_dir(self) -> pathlib.Path:
        """Where results, checkpoints and the resolved config are written."""
        return pathlib.Path(self.out or f"results/{self.name}")

    def run_hparams(self) -> dict[str, list[float]]:
        """Per-run values of every traced hyperparameter (`PPOHParams`' fields): {field: [n_runs
        floats]}; `learning_rates` and `ent_coefs` where the sweep sets them, else `ppo`'s."""
        per_run = {"learning_rate": self.learning_rates, "ent_coef": self.ent_coefs}
        return {f.name: list(per_run.get(f.name) or [getattr(self.ppo, f.name)] * self.n_runs)
                for f in dataclasses.fields(PPOHParams)}

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML-able dict of every field (tuples as lists)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "ppo":
                value = {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
            out[f.name] = _plain(value)
        return out


def _is_str(v: Any) -> bool:
    return isinstance(v, str)


def _or_none(ok):
    return lambda v: v is None or ok(v)


_PER_RUN = ", one per run, or null"
# The kind of each SweepConfig field: (test, what a user should write). Per-run lists are
# checked as lists here; their entries, with the messages that name the run, in `_check_sweep`.
_SWEEP_KINDS = {
    "name": (_is_str, "a string"), "env": (_is_str, "a string"),
    "env_overrides": (lambda v: isinstance(v, Mapping), "a mapping of TaskConfig fields"),
    "n_runs": (kinds.is_whole, "a whole number"), "seed": (kinds.is_whole, "a whole number"),
    "total_timesteps": (kinds.is_whole, "a whole number"),
    "chunk_updates": (kinds.is_whole, "a whole number"),
    "ppo": (lambda v: isinstance(v, PPOConfig), "a PPOConfig"),
    **{name: (_or_none(lambda v: isinstance(v, tuple)), "a list of numbers" + _PER_RUN)
       for name in ("learning_rates", "ent_coefs", "action_noise_stds", "obs_noise_stds")},
    **{name: (_or_none(lambda v: isinstance(v, tuple)), "a list of [low, high] pairs" + _PER_RUN)
       for name in ("pitch_ranges_m_per_rad", "friction_ranges_nm", "grip_torque_ranges_nm",
                    "servo_kp_scale_ranges", "latency_steps_ranges")},
    "out": (_is_str, "a string"),
}
# Per-run DR keys -> the TaskConfig range each run overrides, and the smallest allowed low.
_RUN_RANGES = {"pitch_ranges_m_per_rad": ("pitch_range_m_per_rad", "> 0"),
               "friction_ranges_nm": ("friction_range_nm", ">= 0"),
               "grip_torque_ranges_nm": ("grip_torque_range_nm", "> 0"),
               "servo_kp_scale_ranges": ("servo_kp_scale_range", "> 0"),
               "latency_steps_ranges": ("latency_steps_range", ">= 0")}
# Per-run noise keys -> the TaskConfig std each run overrides (one value per run, >= 0).
_RUN_VALUES = {"action_noise_stds": "action_noise_std", "obs_noise_stds": "obs_noise"}
RUN_RANGE_KEYS = (*_RUN_RANGES, *_RUN_VALUES)  # the sweep keys that give runs their own DR
_PER_RUN_LISTS = ("learning_rates", "ent_coefs", *RUN_RANGE_KEYS)


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _fail(key: str, message: str) -> None:
    raise SweepConfigError(f"sweep config key {key!r}: {message}")


def _check_sweep(cfg: SweepConfig) -> None:
    for name, (ok, want) in _SWEEP_KINDS.items():
        if not ok(getattr(cfg, name)):
            _fail(name, kinds.mismatch(want, getattr(cfg, name)))
    if not cfg.name or "/" in cfg.name:
        _fail("name", f"expected a non-empty folder name without '/', got {cfg.name!r}")
    if cfg.env not in ENV_NAMES:
        _fail("env", f"got {cfg.env!r}; allowed: {list(ENV_NAMES)}")
    for name in ("n_runs", "total_timesteps", "chunk_updates"):
        if getattr(cfg, name) < 1:
            _fail(name, f"must be >= 1, got {getattr(cfg, name)}")
    if cfg.seed < 0:
        _fail("seed", f"must be >= 0, got {cfg.seed}")
    spu = cfg.ppo.samples_per_update
    if cfg.total_timesteps < spu:
        _fail("total_timesteps", f"{cfg.total_timesteps} is less than one PPO update "
                                 f"(ppo.n_envs * ppo.n_steps = {cfg.ppo.n_envs} * {cfg.ppo.n_steps} = {spu} "
                                 f"env steps); set total_timesteps >= {spu} or make ppo.n_envs / ppo.n_steps smaller")
    try:
        task = _task_config(cfg.env_overrides)
    except (ValueError, TypeError) as e:
        _fail("env_overrides", str(e))
    if task.mode == "kinematic" and cfg.env != "unscrew":
        _fail("env_overrides.mode", "'kinematic' has no dynamics, so no thread: use env 'unscrew'")
    for name in ("learning_rates", "ent_coefs"):
        values = getattr(cfg, name)
        if values is None:
            continue
        if len(values) != cfg.n_runs:
            _fail(name, f"needs one value per run (n_runs={cfg.n_runs}), got {len(values)}")
        for v in values:
            if not _is_number(v):
                _fail(name, f"values must be finite floats, got {v!r}")
            if (name == "learning_rates" and v <= 0) or (name == "ent_coefs" and v < 0):
                _fail(name, f"values must be {'> 0' if name == 'learning_rates' else '>= 0'}, "
                            f"got {v!r}")
    for name in _RUN_RANGES:
        _check_run_ranges(cfg, name)
    for name in _RUN_VALUES:
        _check_run_values(cfg, name)


def _check_run_values(cfg: SweepConfig, name: str) -> None:
    """`name` (a per-run noise key) is None or n_runs finite numbers >= 0."""
    values = getattr(cfg, name)
    if values is None:
        return
    if len(values) != cfg.n_runs:
        _fail(name, f"needs one value per run (n_runs={cfg.n_runs}), got {len(values)}")
    for run, v in enumerate(values):
        if not _is_number(v) or v < 0:
            _fail(name, f"run {run}: expected a finite number >= 0, got {v!r}")


def _is_number(v: Any) -> bool:
    """A finite number."""
    return kinds.is_number(v) and math.isfinite(v)


def _check_run_ranges(cfg: SweepConfig, name: str) -> None:
    """`name` (a per-run DR key) is None or n_runs [low, high] pairs within its bound."""
    ranges, bound = getattr(cfg, name), _RUN_RANGES[name][1]
    if ranges is None:
        return
    for run, pair in enumerate(ranges):  # shape first: a flat [low, high] is a common slip
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            _fail(name, f"run {run}: expected a [low, high] pair, got {pair!r}; write "
                        f"[[low, high], ...] with one pair per run")
    if len(ranges) != cfg.n_runs:
        _fail(name, f"needs one [low, high] range per run (n_runs={cfg.n_runs}), "
                    f"got {len(ranges)}")
    for run, pair in enumerate(ranges):
        if not all(_is_number(v) for v in pair):
            _fail(name, f"run {run}: expected finite numbers, got {list(pair)!r}")
        lo, hi = pair
        if lo > hi:
            _fail(name, f"run {run}: low {lo!r} > high {hi!r}; need low <= high")
        if (bound == "> 0" and lo <= 0) or (bound == ">= 0" and lo < 0):
            _fail(name, f"run {run}: low must be {bound}, got {lo!r}")
        try:  # the field's own limits (servo factor <= 10, latency in whole steps <= 2, ...)
            _task_config({**cfg.env_overrides, _RUN_RANGES[name][0]: pair})
        except (ValueError, TypeError) as e:
            _fail(name, f"run {run}: {e}")


def _task_config(overrides: Mapping[str, Any]):
    from bottlefarm.mjx_env import task  # pure Python and NumPy: no JAX import, no compile

    return task.make_task_config(**dict(overrides))


def cpu_device_limit(cfg: SweepConfig) -> int:
    """How many CPU devices the sweep's runs may shard over without an accelerator
    (`mjx_env.xla.split_host_cpu`): one per run in kinematic mode, else one. MJX's physics step
    on several CPU devices can deadlock in jax 0.10's CPU runtime (the first chunk of a 4-run
    `unscrew_thread` sweep on two devices never returned), so sweeps with physics keep one."""
    return cfg.n_runs if _task_config(cfg.env_overrides).mode == "kinematic" else 1


def task_overrides(cfg: SweepConfig) -> dict[str, Any]:
    """`env_overrides` as `mjx_env.make` keyword arguments (ranges as tuples). With per-run servo
    ranges and no servo randomization in env_overrides, the env randomizes over the runs' union
    (its step scales the servos only where its config does; each run still draws its own)."""
    out = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.env_overrides.items()}
    own = cfg.servo_kp_scale_ranges
    if own is not None and tuple(out.get("servo_kp_scale_range", (1.0, 1.0))) == (1.0, 1.0):
        union = (float(min(lo for lo, _ in own)), float(max(hi for _, hi in own)))
        if union != (1.0, 1.0):
            out["servo_kp_scale_range"] = union
    return out


def dr_ranges(cfg: SweepConfig, run: int | None = None) -> dict[str, list[float]]:
    """Resolved DR ranges (defaults included) of run `run`, for checkpoints: its own from the
    per-run keys (`RUN_RANGE_KEYS`) where set, else the env's; run None: the env's
    (`env_overrides` and TaskConfig defaults), which a run without its own ranges uses. Pitch and
    friction are always listed; the grip, servo, latency and noise fields only where the sweep
    sets them per run (a run without them draws the env's)."""
    task = _task_config(cfg.env_overrides)
    out = {"pitch_range_m_per_rad": list(task.pitch_range_m_per_rad),
           "friction_range_nm": list(task.friction_range_nm)}
    if run is None:
        return out
    if not 0 <= run < cfg.n_runs:
        raise IndexError(f"run {run} out of range for n_runs={cfg.n_runs}")
    for name, (field, _) in _RUN_RANGES.items():
        if getattr(cfg, name) is not None:
            cast = int if field == "latency_steps_range" else float
            out[field] = [cast(v) for v in getattr(cfg, name)[run]]
    for name, field in _RUN_VALUES.items():
        if getattr(cfg, name) is not None:
            out[field] = float(getattr(cfg, name)[run])
    return out


def run_dr_ranges(cfg: SweepConfig) -> list[dict[str, tuple[float, float]]] | None:
    """Per-run keyword arguments of the env's `dr_params` ([n_runs] dicts of TaskConfig range
    fields and noise stds), or None when the sweep has no per-run ranges or stds (every reset
    uses the env's own)."""
    if all(getattr(cfg, name) is None for name in RUN_RANGE_KEYS):
        return None
    return [{k: tuple(v) if isinstance(v, list) else v for k, v in dr_ranges(cfg, run).items()}
            for run in range(cfg.n_runs)]


def from_dict(values: Mapping[str, Any]) -> SweepConfig:
    """Defaults overridden by `values` (parsed YAML); unknown keys fail naming the allowed."""
    allowed = [f.name for f in dataclasses.fields(SweepConfig)]
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise SweepConfigError(f"unknown sweep config key(s) {unknown}; allowed keys: {allowed}")
    values = dict(values)
    if "ppo" in values:
        ppo = values["ppo"]
        if not isinstance(ppo, Mapping):
            _fail("ppo", f"expected a mapping of PPOConfig fields, got {ppo!r}")
        try:
            values["ppo"] = PPOConfig.from_dict(ppo)
        except KeyError as e:
            raise SweepConfigError(f"sweep config key 'ppo': {e.args[0]}") from None
        except (TypeError, ValueError) as e:
            raise SweepConfigError(f"sweep config key 'ppo': {e}") from None
    if values.get("env_overrides") is None:
        values.pop("env_overrides", None)
    return SweepConfig(**values)


def apply_sets(values: dict[str, Any], sets: Sequence[str]) -> dict[str, Any]:
    """`key=value` overrides (dotted keys reach nested mappings; values parsed as YAML)."""
    values = {k: dict(v) if isinstance(v, Mapping) else v for k, v in values.items()}
    for item in sets:
        if "=" not in item:
            raise SweepConfigError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        node = values
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise SweepConfigError(f"--set {key}: {part!r} is not a mapping")
        node[parts[-1]] = _parse_yaml(raw, f"--set {item}")
    return values


def _parse_yaml(text: str, source: str) -> Any:
    """`load_yaml(text)`, a syntax error raised as a SweepConfigError naming `source`, line and column."""
    try:
        return load_yaml(text)
    except yaml.YAMLError as e:
        raise SweepConfigError(f"{source}: {describe_yaml_error(e, text)}; fix it and run again") from None


SHIPPED_CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"
"""The shipped sweep configs: the `configs/` folder of the checkout the package is installed from."""


def shipped_configs() -> list[str]:
    """Names of the shipped sweep configs (`quick`, `paper`, ...)."""
    return sorted(p.stem for p in SHIPPED_CONFIGS.glob("*.yaml"))


def resolve_config(path: str | pathlib.Path) -> pathlib.Path:
    """`path` if it is a file; else, for `configs/NAME.yaml`, `NAME.yaml` or `NAME` given relative
    to a folder without it, the shipped config NAME (so `--config configs/quick.yaml` and `--config
    quick` work from any working directory). Raises a `SweepConfigError` naming the shipped ones."""
    path = pathlib.Path(path)
    if path.is_file():
        return path
    parts = path.parts
    if not path.is_absolute() and (len(parts) == 1 or (len(parts) == 2 and parts[0] == "configs")):
        shipped = SHIPPED_CONFIGS / (path.name if path.suffix in (".yaml", ".yml") else f"{path.name}.yaml")
        if shipped.is_file():
            return shipped
    what = "is a folder, not a YAML file" if path.is_dir() else "does not exist"
    names = ", ".join(shipped_configs()) or f"none found in {SHIPPED_CONFIGS}"
    raise SweepConfigError(f"sweep config {path} {what}; name a YAML file or a shipped config ({names})")


def load_sweep(path: str | pathlib.Path | None = None, sets: Sequence[str] = ()) -> SweepConfig:
    """A YAML file's overrides of the defaults (`resolve_config(path)`), then `--set key=value` overrides."""
    if isinstance(sets, str):  # one string would be read character by character
        raise SweepConfigError(f"sets={sets!r}: expected a list of 'key=value' strings, e.g. [{sets!r}]")
    values: dict[str, Any] = {}
    if path is not None:
        path = resolve_config(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise SweepConfigError(f"sweep config {path} cannot be read ({e}); name a readable YAML file") from None
        loaded = _parse_yaml(text, f"sweep config {path}")
        if loaded is not None and not isinstance(loaded, Mapping):
            raise SweepConfigError(f"{path}: expected a mapping of sweep config keys")
        values = dict(loaded or {})
    return from_dict(apply_sets(values, sets))


def save_resolved(cfg: SweepConfig, path: str | pathlib.Path) -> None:
    """Write every field of `cfg` (defaults included) as YAML; `load_sweep` reads it back."""
    pathlib.Path(path).write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
