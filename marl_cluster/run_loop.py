"""The host side of a training run: chunks of jitted updates, metrics, checkpoints, the stop rules
and the final evaluation. `experiments.run` is its command line; a script can call `train_run`.

Between chunks the host writes the metrics, saves the latest checkpoint (and the best, by the
100-episode training win rate), stops on a NaN in the parameters or on a file it cannot write (a
full disk; keeping the last good checkpoint either way) or once every seed is solved, and finally
writes curves.png, eval.json and eval.gif.
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import sys
import time

from marl_cluster import cli, runs


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How one invocation of a run behaves (the config says what is trained)."""

    resume: bool = False  # continue from the latest checkpoint
    target_win_rate: float = 0.9  # stop once every seed's 100-episode win rate reaches this (> 1: never)
    eval_episodes: int = 1000
    gif: bool = True
    max_chunks: int | None = None  # stop after this many chunks of this invocation (continue with resume)
    # stop once every seed has finished this many training episodes, counted from the run's start
    # (resumes included): issue 14's budget for the independent agent, a multiple of the clustered
    # agents' median episodes to 80 %, so that it is not trained far past what the ratio needs
    max_episodes: int | None = None
    # every this many chunks (counted from the run's start), each seed's policy by the mode of its
    # actions plays `mode_check_episodes` fresh battles from the usual spawn, and mode_checks.csv
    # records its win rate beside the training episodes it had had: how the deterministic policy
    # learns, which the training win rate (the samples') can hide, e.g. for 45 independently
    # sampling units. None: no checks (a multi-process run makes none either).
    mode_check_every: int | None = None
    mode_check_episodes: int = 200
    # before stopping as solved, every seed's policy by the mode of its actions must also reach
    # target_win_rate over this many evaluation battles from the usual spawn (the training win rate
    # is the sampled policy's, partly from the spawn curriculum's easier starts, and a policy
    # stopped on it alone can win far less by its mode: 53 % against 89 % sampled on defense).
    # The battles are played 100 at a time and a check ends once it cannot pass
    # (`evaluation.reaches_win_rate`). 0 (experiments.run's is 500) judges by the training win rate
    # alone, as does a multi-process run (process 0 evaluates alone).
    stop_check_episodes: int = 0
    # trace this invocation's N-th chunk (from 1, the one that compiles) with jax.profiler into
    # OUT/profile (process i of a multi-process run into OUT/profile/process_i); None: no trace
    profile_chunk: int | None = None
    # time.time() when this invocation started (experiments.run sets it before importing jax), so
    # eval.json can say how long launch to the end of training took, compiles included
    launched_at: float | None = None


def mesh_devices(per_process: int | None) -> list:
    """The first `per_process` local devices of every process (all if None), in process order."""
    import jax

    from marl_cluster import parallel

    n = len(parallel.resolve_devices(per_process))
    by_process = {}
    for d in jax.devices():
        by_process.setdefault(d.process_index, []).append(d)
    return [d for p in sorted(by_process) for d in by_process[p][:n]]


def _profile_dir(out: str) -> str:
    """Where `RunOptions.profile_chunk`'s trace goes: OUT/profile, one folder a process when several."""
    import jax

    d = os.path.join(out, "profile")
    return d if jax.process_count() == 1 else os.path.join(d, f"process_{jax.process_index()}")


def _replay_window(window, episodes, out: str, start_update: int) -> float:
    """Feed a resumed run's metrics up to `start_update` into `window` and each seed's finished
    episodes into `episodes` ([S], in place); the best mean win rate they reached (-1 if no full
    window), so "best", "solved" and the episode budget carry on exactly where the run stopped."""
    from marl_cluster import metrics

    best = -1.0
    path = os.path.join(out, "metrics.csv")
    if not os.path.exists(path):
        return best
    past = [r for r in metrics.read_csv(path) if r["update"] <= start_update]
    for u in sorted({r["update"] for r in past}):
        rows = [r for r in past if r["update"] == u]
        window.add(rows)
        _count_episodes(episodes, rows)
        if window.full().all():
            best = max(best, window.mean())
    return best


def _count_episodes(episodes, rows) -> None:
    """Add one chunk's finished episodes (`chunk_rows`, one row per seed) to `episodes` [S]."""
    for r in rows:
        episodes[int(r["seed"])] += float(r["episodes"])


def _mode_rows(checks: list[dict], update: int, steps_per_update: int, episodes) -> list[dict]:
    """mode_checks.csv's rows for one update's mode checks (periodic or the stop rule's), a seed each,
    beside each seed's training episodes so far."""
    return [{"seed": s, "update": update, "env_steps": update * steps_per_update, "train_episodes": episodes[s],
             "battles": ch["episodes"], "win_rate": ch["win_rate"]} for s, ch in enumerate(checks)]


def _mode_check(trainer, state, cfg, episodes: int, update: int, target: float) -> list[dict]:
    """The stop rule's check: whether every seed's deterministic policy wins `target` of `episodes`
    battles from the usual spawn, drawn afresh for each `update` (never the final evaluation's), so
    a resumed run checks the same battles. Seeds are checked in turn up to the first that falls
    short, each ending early once it cannot reach `target` (`evaluation.reaches_win_rate`); one
    {"win_rate", "episodes", "reached"} per seed checked."""
    from marl_cluster import evaluation

    out = []
    for s in range(cfg.n_seeds):
        out.append(evaluation.reaches_win_rate(trainer, state, cfg, episodes, target, s, battles=update))
        if not out[-1]["reached"]:
            break
    return out


def _lost_peer(error, update: int, saved: int | None, bar) -> None:
    """A collective failed in a multi-process run because a peer died (its sockets closed, so Gloo's
    all-reduce fails at once): one line naming the lost process and the checkpoint to resume from,
    then exit 2 at once. A normal exit would wait on JAX's shutdown barrier, which the dead peer
    never reaches, and abort from C++ with a stack trace after --dist-timeout."""
    import jax

    n, me = jax.process_count(), jax.process_index()
    who = f"process {1 - me}" if n == 2 else "another process"
    first = next((line.strip() for line in str(error).splitlines() if line.strip()), type(error).__name__)
    bar.close()
    print(f"error: process {me} of {n} lost {who} during the chunk after update {update} ({first[:160]}); "
          f"the last checkpoint is update {saved}: relaunch every process with --resume", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(2)


def train_run(cfg, out: str, devices: list, opts: RunOptions = RunOptions()) -> int:
    """Train `cfg` into the (already claimed) run directory `out` over `devices`; 0 on success, 1
    after a NaN stop, 2 when there is nothing to resume or the run's files could not be written."""
    import jax
    import numpy as np
    from tqdm import tqdm

    from marl_cluster import distributed, evaluation, metrics
    from marl_cluster.agents.train import compile_trainer, make_train
    from marl_cluster.checkpoint import RunCheckpoints

    primary = distributed.is_primary()
    trainer = make_train(cfg)
    compiled = compile_trainer(trainer, devices)
    state = compiled.init()
    ckpt = RunCheckpoints(out)
    start_update = 0
    if opts.resume:
        try:
            start_update, state = ckpt.restore_latest(state)
        except (FileNotFoundError, RuntimeError, ValueError) as e:
            return cli.fail(e)
    checking_modes = opts.mode_check_every is not None and jax.process_count() == 1
    # kmeans_learned: metrics.csv also says how often each type weight was picked
    type_weights = cfg.env.learned_type_weights if trainer.env.n_cluster_choices else ()
    if primary:
        columns = metrics.COLUMNS + metrics.choice_columns(type_weights)
        csv = metrics.MetricsCSV(os.path.join(out, "metrics.csv"), start_update if opts.resume else None, columns)
        tb = metrics.TensorBoard(os.path.join(out, "tb"), columns)
        if checking_modes:
            mode_csv = metrics.MetricsCSV(os.path.join(out, "mode_checks.csv"), start_update if opts.resume else None,
                                          metrics.MODE_CHECK_COLUMNS)
    per_chunk = cfg.updates_per_chunk
    steps_per_chunk = per_chunk * cfg.steps_per_update
    done_chunks = start_update // per_chunk
    # "best" and "solved" are judged on each seed's latest >= 100 episodes, not on one sparse chunk
    window = metrics.WinWindow(cfg.n_seeds)
    episodes = np.zeros(cfg.n_seeds)  # each seed's finished training episodes since the run began
    best = _replay_window(window, episodes, out, start_update) if opts.resume else -1.0
    bar = tqdm(total=cfg.n_chunks * steps_per_chunk, initial=done_chunks * steps_per_chunk, unit="step",
               unit_scale=True, dynamic_ncols=True, desc=cfg.env.sim.map, disable=not primary)
    t0 = time.perf_counter()
    if primary and opts.launched_at is not None:
        runs.record_launch(out, opts.launched_at, time.time(), start_update, devices)
    stop_checks = []  # the mode evaluations a solved-looking chunk triggered (RunOptions.stop_check_episodes)
    status = "budget spent" if opts.max_chunks is None else "paused"
    last = cfg.n_chunks if opts.max_chunks is None else min(cfg.n_chunks, done_chunks + opts.max_chunks)
    if opts.resume and opts.max_episodes is not None and episodes.min() >= opts.max_episodes:
        # the budget was met at the checkpoint: the run had stopped there and was interrupted
        # before its evaluation, so it trains nothing more (an uninterrupted run trained no more)
        status, last = "episode budget", done_chunks
    for c in range(done_chunks, last):
        tracing = opts.profile_chunk == c - done_chunks + 1
        if tracing:
            jax.profiler.start_trace(_profile_dir(out), create_perfetto_trace=True)
        tc = time.perf_counter()
        try:
            new_state, m = compiled.chunk(state)
            jax.block_until_ready(new_state)
            if tracing:
                jax.profiler.stop_trace()
            m = distributed.host_copy(m)
        except jax.errors.JaxRuntimeError as e:
            if jax.process_count() == 1:
                raise
            _lost_peer(e, c * per_chunk, ckpt.latest_step(), bar)
        if not bool(np.all(np.asarray(m.params_finite))):
            bad = int(np.argmin(np.asarray(m.params_finite).all(axis=1)))
            print(f"\nerror: NaN or inf in the parameters of seed {bad} during updates "
                  f"{c * per_chunk + 1}-{(c + 1) * per_chunk}; stopped, the last good checkpoint is kept "
                  f"(update {c * per_chunk})", file=sys.stderr)
            status = "nan"
            break
        state = new_state
        update = (c + 1) * per_chunk
        sps = steps_per_chunk * cfg.n_seeds / (time.perf_counter() - tc)
        rows = metrics.chunk_rows(m, update, update * cfg.steps_per_update, time.perf_counter() - t0, sps,
                                  type_weights)
        window.add(rows)
        _count_episodes(episodes, rows)
        mean_win = window.mean()
        # the first checkpoint is also the first "best", until every seed has 100 episodes to be
        # judged on (before that a seed's rate can be 1.00 off its first three episodes)
        measured = bool(window.full().all())
        is_best = (measured and mean_win > best) or ckpt.best.latest_step() is None
        best = max(best, mean_win) if measured else best
        try:
            if primary:
                csv.write(rows)
                tb.write(rows)
            ckpt.save(update, state, best=bool(is_best))
        except OSError as e:
            # a full disk or a directory gone read-only: stop here, keeping the last good
            # checkpoint (orbax renames a checkpoint into place only once it is complete); a metrics
            # row already written is dropped by the resume, which goes back to that checkpoint
            disk_error = (f"could not write the run's files at update {update} ({e.strerror or e}); stopped, "
                          f"the last good checkpoint is kept (update {ckpt.latest_step()}); free space and --resume")
            status = "disk"
            break
        if checking_modes and (c + 1) % opts.mode_check_every == 0:
            # the battles are drawn from the update, so a resumed run replays the same checks
            checks = [evaluation.reaches_win_rate(trainer, state, cfg, opts.mode_check_episodes, 0.0, s, battles=update)
                      for s in range(cfg.n_seeds)]
            mode_csv.write(_mode_rows(checks, update, cfg.steps_per_update, episodes))
        bar.update(steps_per_chunk)
        rets = [r["mean_return"] for r in rows if np.isfinite(r["mean_return"])]
        bar.set_postfix(sps=f"{sps:,.0f}", win=f"{mean_win:.2f}", ret=f"{np.mean(rets):.2f}" if rets else "-")
        if measured and window.rates().min() >= opts.target_win_rate:
            passed = True
            if opts.stop_check_episodes and jax.process_count() == 1:
                checks = _mode_check(trainer, state, cfg, opts.stop_check_episodes, update, opts.target_win_rate)
                stop_checks.append({"update": update, "mode_win_rates": [c["win_rate"] for c in checks],
                                    "episodes": [c["episodes"] for c in checks]})
                if checking_modes and primary:  # the same measurement as a periodic check (experiments.compare)
                    mode_csv.write(_mode_rows(checks, update, cfg.steps_per_update, episodes))
                passed = all(c["reached"] for c in checks)
                if not passed:
                    played = ", ".join(f"{c['win_rate']:.2f} of {c['episodes']}" for c in checks)
                    bar.write(f"update {update}: the training win rate reached {opts.target_win_rate} but the "
                              f"{cfg.deterministic_action} wins {played} evaluation battles (of "
                              f"{opts.stop_check_episodes} at most); training on")
            if passed:
                status = "solved"
                break
        if opts.max_episodes is not None and episodes.min() >= opts.max_episodes:
            status = "episode budget"
            break
    bar.close()
    t_trained = time.time()
    # before the evaluation compiles its own programs: the training's peak, KiB on Linux
    rss_trained = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if status == "disk":
        try:
            ckpt.close()
        except OSError:
            pass  # the write that failed may fail again as orbax finishes
        return cli.fail(disk_error)  # after the progress bar's last line, so it is the last line
    ckpt.close()
    if not primary:
        return 1 if status == "nan" else 0
    tb.close()
    rows = metrics.read_csv(os.path.join(out, "metrics.csv"))
    if rows:
        metrics.plot_curves({cfg.env.decomposition: metrics.over_last_episodes(rows)},
                            os.path.join(out, "curves.png"),
                            title=f"{cfg.env.sim.map} ({cfg.env.decomposition}): last 100 episodes, each seed "
                                  "and their mean")
    summary = evaluation.evaluate_run(trainer, state, cfg, out, opts.eval_episodes)
    if opts.gif:
        evaluation.save_policy_gif(trainer, state, cfg, os.path.join(out, "eval.gif"))
    summary["stopped"] = status
    if stop_checks:
        summary["stop_checks"] = stop_checks
    summary["train_wall_s"] = time.perf_counter() - t0
    if opts.launched_at is not None:
        summary["launch_to_train_end_s"] = t_trained - opts.launched_at
    summary["peak_rss_mib_train"] = rss_trained  # this launch's, not summed over resumes
    runs.write_json(os.path.join(out, "eval.json"), summary)
    print(json.dumps(summary))
    return 1 if status == "nan" else 0
