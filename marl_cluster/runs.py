"""Run directories: the config a run is built from, the directory it claims, and reading it back.

A run directory (`experiments.run`) holds config.json, launch.json (the process count),
metrics.csv, tb/, checkpoints/{latest,best}, curves.png, eval.json and eval.gif; a sweep directory
(`experiments.sweep`) holds sweep.json and one run directory per configuration. Everything here
that reads one of those files raises a ValueError naming the file and what is wrong with it,
never a bare JSON, CSV or key error, so that a command line can print it as one line.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys

# ---------------------------------------------------------------------- result files
#: What a run or sweep directory keeps besides its checkpoints and TensorBoard events: the files
#: every quoted number is computed from, small enough to commit (`experiments.archive`).
RESULT_SUFFIXES = (".json", ".csv", ".md", ".png")
#: In a run directory, written by hand: what shared the machine with it (its wall-clock is then no
#: measurement), and the machine it was launched on, for runs whose launch.json lacks it.
SHARED = "shared_machine.txt"
MACHINE = "machine.txt"
#: and those notes, which the suffixes above would leave behind
RESULT_NAMES = (MACHINE, SHARED)
#: Sub-directories that are never copied: the weights and the TensorBoard events.
HEAVY_DIRS = ("checkpoints", "tb")


def copy_results(src: str, dst: str, keep_existing: bool = False) -> list[str]:
    """Copy the result files (RESULT_SUFFIXES) of the run or sweep tree `src` into `dst`, keeping
    its layout and skipping HEAVY_DIRS and temporary files; the paths copied, relative to `src`.

    The same call the other way round, with `keep_existing`, restores a sweep's finished runs into
    a fresh directory (a sweep skips every configuration whose sweep_run.json is there) without
    touching a file already there: a run that went on after its files were kept has newer ones."""
    if not os.path.isdir(src):
        raise ValueError(f"{src} is not a directory")
    if os.path.abspath(dst) == os.path.abspath(src) or os.path.abspath(dst).startswith(os.path.abspath(src) + os.sep):
        raise ValueError(f"the destination {dst} lies inside the source {src}")
    copied = []
    for root, dirs, files in os.walk(src):
        dirs[:] = sorted(d for d in dirs if d not in HEAVY_DIRS)
        for name in sorted(files):
            if not (name.endswith(RESULT_SUFFIXES) or name in RESULT_NAMES) or name.endswith(".tmp"):
                continue
            rel = os.path.relpath(os.path.join(root, name), src)
            target = os.path.join(dst, rel)
            if keep_existing and os.path.exists(target):
                continue
            os.makedirs(os.path.dirname(target), exist_ok=True)
            shutil.copy2(os.path.join(root, name), target + ".tmp")
            os.replace(target + ".tmp", target)
            copied.append(rel)
    return copied


# ---------------------------------------------------------------------- JSON files
def write_json(path: str, obj, indent: int | None = 2) -> None:
    """Write `obj` to `path` atomically: a reader sees the old file or the new one, never half."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=indent)
    os.replace(tmp, path)


def read_json(path: str, kind: type | None = dict):
    """The JSON value in `path` (checked to be a `kind`, default an object); a ValueError naming the
    file if it is missing, unreadable or not that."""
    try:
        with open(path) as f:
            value = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{path} is missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} cannot be read: {e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None
    if kind is not None and not isinstance(value, kind):
        raise ValueError(f"{path} must hold a JSON {'object' if kind is dict else kind.__name__}, "
                         f"got {type(value).__name__}")
    return value


def differences(old, new, prefix: str = "") -> list[str]:
    """'field: old -> new' for every leaf in which two nested dicts differ (dotted names)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            name = f"{prefix}{key}"
            if key not in old or key not in new:
                out.append(f"{name}: {old.get(key, '(absent)')!r} -> {new.get(key, '(absent)')!r}")
            else:
                out += differences(old[key], new[key], name + ".")
        return out
    return [] if old == new else [f"{prefix[:-1] if prefix.endswith('.') else prefix}: {old!r} -> {new!r}"]


def claim_dir(out: str, name: str, ident: dict, resume: bool, what: str, normalise=None) -> None:
    """Create `out` holding `ident` as `out/name`, refusing (ValueError) to mix two different
    {what}s in one directory, to restart one without `resume`, or to resume one that is not there.
    `normalise(held) -> dict`, if given, brings what an older version wrote to today's form first."""
    path = os.path.join(out, name)
    if os.path.exists(path):
        held = read_json(path)
        if normalise is not None:
            held = normalise(held)
        if held != ident:
            diff = differences(held, ident)
            shown = "; ".join(diff[:5]) + (f"; and {len(diff) - 5} more" if len(diff) > 5 else "")
            raise ValueError(f"{out} holds a different {what} (its {name} differs: {shown}); "
                             "pass the same settings again or choose another --out")
        if not resume:
            raise ValueError(f"{out} already holds this {what}; pass --resume to continue it or choose another --out")
    elif resume:
        raise ValueError(f"--resume: {out} holds no {what} (no {name})")
    os.makedirs(out, exist_ok=True)
    write_json(path, ident)


# ---------------------------------------------------------------------- building a run's config
def parse_count(text, flag: str) -> int:
    """A positive count given as an int or a float literal ('3e5'); a ValueError naming `flag`."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{flag} must be a number such as 300000 or 3e5, got {text!r}") from None
    if not value >= 1 or value != int(value) or value == float("inf"):
        raise ValueError(f"{flag} must be a whole number >= 1, got {text!r}")
    return int(value)


def build_config(map_name: str, preset: str = "fast", decomposition: str = "kmeans", k: int = 4,
                 battles: int | None = None, seed: int = 0, seeds: int = 1, total_steps=None,
                 updates_per_chunk: int | None = None, overrides=()):
    """The validated `TrainConfig` a run is made from, as the command line gives it: the map's
    defaults for the preset, then `overrides` ('FIELD=VALUE', dotted for nested fields, applied
    first so that a tiny `total_steps` can follow a shorter `n_steps`), then the top-level flags.
    A ValueError names the field and what it allows."""
    from marl_cluster.env import check_config, default_train_config

    kw = {} if battles is None else {"n_battles": battles}
    cfg = default_train_config(map_name, preset, decomposition=decomposition, k=k, **kw)
    top = {"seed": seed, "n_seeds": seeds}
    if total_steps is not None:
        top["total_steps"] = parse_count(total_steps, "--total-steps")
    if updates_per_chunk is not None:
        top["updates_per_chunk"] = updates_per_chunk
    cfg = dataclasses.replace(apply_overrides(cfg, overrides, check=False), **top)
    check_config(cfg.env)  # what the overrides changed that depends on the map (k, the army sizes)
    return cfg


def check_run_seed(cfg, seed_index: int) -> None:
    """A ValueError unless `seed_index` is one of the run's seeds (`--run-seed`)."""
    if not 0 <= seed_index < cfg.n_seeds:
        raise ValueError(f"--run-seed {seed_index} is out of range: the run has {cfg.n_seeds} seed(s), "
                         f"so it is in [0, {cfg.n_seeds - 1}]")


def apply_overrides(cfg, overrides=(), check: bool = True):
    """`cfg` with each 'FIELD=VALUE' of `overrides` applied in order (`config.override`), then
    checked against its map (`env.check_config`) unless `check` is False; a ValueError names the
    field and what it allows."""
    from marl_cluster.config import override
    from marl_cluster.env import check_config

    for item in overrides or ():
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        cfg = override(cfg, key.strip(), value.strip())
    if check and overrides:
        check_config(cfg.env)
    return cfg


def default_out(cfg) -> str:
    """runs/MAP_DECOMPOSITION_kK_PRESET_seedS (k 'all' for the independent decomposition)."""
    e = cfg.env
    k = "all" if e.decomposition == "independent" else e.k
    return os.path.join("runs", f"{e.sim.map}_{e.decomposition}_k{k}_{cfg.preset}_seed{cfg.seed}")


MIN_FREE_MB = 64  # a run's checkpoints (two latest, one best) of the fast preset take a few MiB


def check_writable(out: str, min_free_mb: float = MIN_FREE_MB) -> None:
    """A ValueError naming `out` and the reason unless a run can write there: a probe file is
    created, written to disk and removed (so a read-only, unwritable or full disk is refused before
    anything compiles, root or not), and the disk has `min_free_mb` free."""
    probe = os.path.join(out, ".write_probe")
    try:
        os.makedirs(out, exist_ok=True)
        with open(probe, "wb") as f:
            f.write(bytes(4096))
            f.flush()
            os.fsync(f.fileno())
        os.remove(probe)
    except OSError as e:
        raise ValueError(f"cannot write the run directory {out}: {e.strerror or e}") from None
    free = shutil.disk_usage(out).free / 2**20
    if free < min_free_mb:
        raise ValueError(f"the disk of the run directory {out} has {free:.0f} MiB free; a run needs at "
                         f"least {min_free_mb:.0f} MiB for its checkpoints")


def has_checkpoint(out: str) -> bool:
    """Whether the run directory `out` holds a complete latest checkpoint. orbax writes each one
    under a temporary name and renames it to its step when it is complete, so a step-named
    directory is a complete checkpoint and anything else is a write that never finished."""
    d = os.path.join(out, "checkpoints", "latest")
    return os.path.isdir(d) and any(n.isdigit() for n in os.listdir(d))


# what a run writes as it trains; a run that never completed a checkpoint has nothing else worth
# keeping, so a restart removes them (metrics rows with no checkpoint behind them included)
RUN_PRODUCTS = ("checkpoints", "tb", "metrics.csv", "mode_checks.csv", "launch.json", "curves.png", "eval.json",
                "eval.gif")


def prepare_run_dir(out: str, cfg_dict: dict, resume: bool) -> bool:
    """Create the run directory with its config.json, refusing to mix two different runs in one;
    True when the run resumes from a checkpoint. A config.json written by an older version (a
    stored resolution, fields added since) is read back through `train_config_from_dict` first, so
    such a run still resumes.

    A directory that holds this run but no complete checkpoint (a run killed before its first save,
    during its first compile) starts fresh, with or without `resume`, saying so in one line on
    stderr: what it wrote is removed, so no metrics row outlives the checkpoint it would need."""
    from marl_cluster.config import config_to_dict, train_config_from_dict

    restart = os.path.exists(os.path.join(out, "config.json")) and not has_checkpoint(out)
    claim_dir(out, "config.json", cfg_dict, resume or restart, "run",
              normalise=lambda held: config_to_dict(train_config_from_dict(held)))
    if restart:
        for name in RUN_PRODUCTS:
            path = os.path.join(out, name)
            if os.path.isdir(path):
                shutil.rmtree(path)
            elif os.path.exists(path):
                os.remove(path)
        print(f"{out} holds this run but no complete checkpoint (it stopped before its first): "
              "starting it fresh", file=sys.stderr)
    return resume and not restart


def check_launch(out: str, processes: int, resume: bool) -> None:
    """A run resumes on the process count it started with (its battles are split that way)."""
    path = os.path.join(out, "launch.json")
    if resume and os.path.exists(path):
        was = read_json(path).get("processes")
        if not isinstance(was, int):
            raise ValueError(f"{path} must hold {{\"processes\": N}}, got {was!r} for 'processes'")
        if was != processes:
            raise ValueError(f"--resume: {out} was started on {was} processes; resume it on {was}, not {processes}")


def machine(devices=None) -> str:
    """This machine in a few words, so that wall-clocks from different machines are never set side
    by side: the CPU's model name, the CPUs this process may use and, when `devices` (JAX devices)
    are accelerators, their count and kind; e.g. 'AMD EPYC (2 CPUs)' or 'AMD EPYC (16 CPUs), 1 ×
    NVIDIA H100 80GB HBM3'."""
    import platform

    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:  # not Linux
        pass
    model = " ".join((model or platform.processor() or platform.machine() or "unknown CPU").split())
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    text = f"{model} ({cpus} CPUs)"
    accelerators = [d for d in devices or () if d.platform != "cpu"]
    if accelerators:
        text += f", {len(accelerators)} × {accelerators[0].device_kind}"
    return text


def run_machine(run_dir: str) -> str:
    """The machine a run was launched on: launch.json's `machine`, else the line of MACHINE (written
    by whoever knows, for a run from before launch.json recorded it), else ''."""
    launch = os.path.join(run_dir, "launch.json")
    held = read_json(launch).get("machine", "") if os.path.exists(launch) else ""
    if not held and os.path.exists(os.path.join(run_dir, MACHINE)):
        with open(os.path.join(run_dir, MACHINE)) as f:
            held = " ".join(f.read().split())
    return held if isinstance(held, str) else ""


def write_launch(out: str, processes: int, devices=None) -> None:
    """launch.json, the first time the run starts: the process count and the machine (`machine`)."""
    path = os.path.join(out, "launch.json")
    if not os.path.exists(path):
        write_json(path, {"processes": processes, "machine": machine(devices)}, indent=None)


def record_launch(out: str, launched_at: float, chunks_start: float, from_update: int, devices=None) -> None:
    """Add this launch to launch.json's `launches`: when the process started (`launched_at`, epoch
    seconds), when its chunks' clock (metrics.csv `wall_s`) started (`chunks_start`), the update it
    starts from and its machine. With every launch recorded, a resumed run's wall-clock is still a
    measurement (`summaries.run_clock`)."""
    path = os.path.join(out, "launch.json")
    held = read_json(path) if os.path.exists(path) else {}
    held.setdefault("launches", []).append({
        "launched_at": round(launched_at, 3), "chunks_start": round(chunks_start, 3),
        "from_update": int(from_update), "machine": machine(devices)})
    write_json(path, held, indent=None)


# ---------------------------------------------------------------------- reading a run back
def load_config(run_dir: str):
    """The `TrainConfig` of a run directory (its config.json); a ValueError if the directory holds no
    run or the file does not describe a valid one."""
    from marl_cluster.config import train_config_from_dict
    from marl_cluster.env import check_config

    if not os.path.isdir(run_dir):
        raise ValueError(f"{run_dir} is not a directory")
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise ValueError(f"{run_dir} holds no run (no config.json)")
    d = read_json(path)
    try:
        cfg = train_config_from_dict(d)
        check_config(cfg.env)  # what depends on the map: the trainer would raise it after the restore
        return cfg
    except ValueError as e:
        raise ValueError(f"{path} does not describe a valid run: {e}") from None
    except (KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path} does not describe a run ({type(e).__name__}: {e}); "
                         "it should be the config.json experiments.run wrote") from None


def read_metrics(run_dir: str) -> list[dict]:
    """The rows of a run directory's metrics.csv as floats (`metrics.read_csv`); a ValueError if the
    file is missing or garbled."""
    from marl_cluster import metrics

    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        raise ValueError(f"{run_dir} holds no metrics.csv")
    return metrics.read_csv(path)


_TRAINERS: dict = {}  # config -> trainer: the checkpoints of one run share one compiled evaluation


def _trainer(cfg, make_train):
    if cfg not in _TRAINERS:
        if len(_TRAINERS) >= 4:
            _TRAINERS.pop(next(iter(_TRAINERS)))
        _TRAINERS[cfg] = make_train(cfg)
    return _TRAINERS[cfg]


def load_run(run_dir: str, which: str = "latest", deterministic_action: str | None = None, overrides=()):
    """(config, trainer, train state with a leading seed axis, update) of a run directory's `latest`
    or `best` checkpoint, on this process's first device whatever layout it was saved from.
    `deterministic_action` ("mode" or "mean") replaces the run's own (`TrainConfig`), which changes
    what its deterministic policy plays and nothing it learned. `overrides` ('FIELD=VALUE') change
    the config it is played under, e.g. `env.sim.live_enemies=40` or, for a run whose network does
    not depend on the army's size (`critic_units=pooled`), `env.sim.n_enemies=52`: the checkpoint
    is restored under the run's own config and its network played under the changed one, so the
    returned state's rollout arrays keep the run's sizes and only its parameters are meant for the
    returned trainer. An override that changes the parameters' shapes is a ValueError naming the
    first array that differs.
    ValueError for a directory that holds no readable run; FileNotFoundError / RuntimeError for a
    missing or unreadable checkpoint."""
    import jax

    from marl_cluster.agents.train import make_train
    from marl_cluster.checkpoint import RunCheckpoints

    if which not in ("latest", "best"):
        raise ValueError(f"checkpoint must be 'latest' or 'best', got {which!r}")
    saved = load_config(run_dir)
    cfg = apply_overrides(saved, overrides)
    if deterministic_action is not None:
        saved = dataclasses.replace(saved, deterministic_action=deterministic_action)
        cfg = dataclasses.replace(cfg, deterministic_action=deterministic_action)
    trainer = _trainer(saved, make_train)
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.n_seeds)
    like = jax.eval_shape(jax.vmap(trainer.init), keys)
    if cfg != saved:
        played = _trainer(cfg, make_train)
        _check_same_network(jax.eval_shape(jax.vmap(played.init), keys), like, saved, overrides)
        trainer = played
    one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    like = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=one), like)
    ckpt = RunCheckpoints(run_dir)
    try:
        step, state = ckpt.restore_latest(like) if which == "latest" else ckpt.restore_best(like)
    finally:
        ckpt.close()
    return cfg, trainer, state, step


def _check_same_network(played, saved_like, saved, overrides) -> None:
    """ValueError unless the network under the changed config has the saved one's parameter shapes."""
    import jax

    want = jax.tree_util.tree_flatten_with_path({"params": saved_like.params, "batch_stats": saved_like.batch_stats})[0]
    got = dict(jax.tree_util.tree_flatten_with_path({"params": played.params, "batch_stats": played.batch_stats})[0])
    for path, a in want:
        b = got.get(path)
        if b is None or b.shape != a.shape:
            name = jax.tree_util.keystr(path)
            hint = (" (the run's critic flattens every unit, so its army size is fixed: train with "
                    "--set critic_units=pooled to play other sizes)" if saved.critic_units == "flat" else "")
            raise ValueError(f"--set {' '.join(overrides)} changes the network: {name} is "
                             f"{tuple(a.shape)} in the run and {None if b is None else tuple(b.shape)} "
                             f"under the change{hint}")
