"""The speedup experiment: POLISH's parallel segment search against one global sequential
search, for the same policy and the same start states (paper Section 6.4, Figure 3c).

- global sequential search: the expert run over the whole T-step trajectory on one worker
  (t = T, W = 1), as methods that plan globally do;
- POLISH: the trajectory's segments of length t spread over W MCTS workers.

Three modes, each labelled in every row:
- ``real``: real MuJoCo physics on this machine's cores;
- ``emulated``: several Ray nodes on this machine (``ray.cluster_utils.Cluster``) and an env
  whose physics is a calibrated wait (``envs/emulated.py``), so 32 workers fit on 2 cores while
  scheduling, transfers and broadcasts stay real Ray; times are scaled by the stated factor;
- ``model``: per-segment times measured on real compute plus measured Ray overheads, predicting
  W = 8, 32, 128 (a list schedule of the measured segments).

Every configuration runs one real POLISH iteration through the driver (rollout, search, train,
broadcast; evaluation off), with the same seed, so the trajectory and start states are the same.
"""

from __future__ import annotations

import itertools
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from polish_dist import metric_keys as mk
from polish_dist.algorithm.search.settings import SearchConfig
from polish_dist.config import Config, SchedulingConfig, from_dict
from polish_dist.studies.tables import write_csv
from polish_dist.metrics import Display, read_metrics

FIELDS = ["mode", "env", "t", "workers", "pipeline", "segments", "datagen_s", "iteration_s",
          "ideal_s", "speedup_datagen", "speedup_iteration", "efficiency", "segment_slowdown",
          "ray_overhead_s", "ray_overhead_share", "search_overhead_s", "handoff_s",
          "search_env_steps", "cpu_cores",
          "machine_cpu_cores", "segment_batch", "calls"]


# Where the benchmark's search starts from, against the config's defaults.
SEARCH_DEFAULTS = {"q_normalization": "tree"}


@dataclass
class SpeedupSpec:
    env: str = "Hopper-v5"
    policy: str | None = None
    t_values: list[int] = field(default_factory=lambda: [1, 4, 32, 256, 1000])
    workers: list[int] = field(default_factory=lambda: [1, 2])
    episode_steps: int = 1000  # T
    rollouts: int = 1  # trajectories per iteration
    # The search measured. Its Q bounds are the authors' tree-wide ones (SEARCH_DEFAULTS), so
    # that the global search and the segments do the same work per step: with bounds per node
    # (polish-dist's default) a node's best child dominates UCT and the tree grows along one
    # line, so a global search reaches the time limit early and most of its later simulations
    # end there without expanding (docs/speedup.md). The default expert: num_actions 8,
    # simulations 0, rollout_steps 64, guard return_to_go.
    search: SearchConfig = field(default_factory=lambda: SearchConfig(**SEARCH_DEFAULTS))
    seed: int = 0
    pipeline: list[bool] = field(default_factory=lambda: [True, False])
    modes: list[str] = field(default_factory=lambda: ["real", "model"])
    emulated_workers: list[int] = field(default_factory=lambda: [2, 8, 32])
    emulated_nodes: int = 4
    emulate_scale: float = 10.0  # emulated physics sleeps this many times the measured step
    # the physics step to scale instead of measuring it (runs compared side by side then sleep
    # the same; this shared machine's measured step drifts by up to 1.5x between runs)
    physics_step_s: float | None = None
    model_workers: list[int] = field(default_factory=lambda: [8, 32, 128])
    out: Path = Path("runs/bench_speedup")
    env_kwargs: dict = field(default_factory=dict)
    address: str | None = None  # real mode: a running Ray cluster ("auto" on a ray up cluster)
    # scheduling.segment_batch values measured side by side for every (t, W) (None: sized
    # automatically; 1: one call per segment)
    segment_batch: list = field(default_factory=lambda: [None])
    # Validation episodes after the update (validation.episodes): 0 times the paper's
    # iteration (rollout, search, training); polish-dist's validation is timed apart when on.
    validation_episodes: int = 0
    stream_interval_s: float = SchedulingConfig.stream_interval_s

    def config(self, t: int, workers: int, pipeline: bool, logdir: str,
               emulate_step_s: float | None = None, batch: int | None = None) -> Config:
        return from_dict({
            "env": {"id": self.env, "max_episode_steps": self.episode_steps,
                    "kwargs": self.env_kwargs, "emulate_step_s": emulate_step_s},
            "policy": {"init": self.policy},
            "algo": {"iterations": 1, "segment_length": t, "rollouts": self.rollouts},
            "validation": {"episodes": self.validation_episodes},
            # (no root noise where no simulation would read the prior it perturbs)
            "search": {**self.search.to_dict(), "dirichlet_weight":
                       self.search.dirichlet_weight if self.search.simulations else 0.0},
            "eval": {"episodes": 0},
            "run": {"workers": workers, "seed": self.seed, "logdir": logdir},
            "scheduling": {"pipeline": pipeline, "stream_interval_s": self.stream_interval_s,
                           "segment_batch": batch},
        })


# ---------------------------------------------------------------------- one measured run
def _proc_cpu_seconds(pids) -> float:
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        except (OSError, IndexError, ValueError):
            pass
    return total


def _machine_busy_seconds() -> float:
    vals = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = vals[3] + vals[4]
    return (sum(vals) - idle) / os.sysconf("SC_CLK_TCK")


def measure(spec: SpeedupSpec, t: int, workers: list, rollout_workers: list, pipeline: bool,
            emulate_step_s: float | None = None, batch: int | None = None) -> dict:
    """One POLISH iteration with ``len(workers)`` MCTS workers; its timings."""
    from polish_dist.distributed.driver import Driver
    from polish_dist.distributed.group import ActorGroup

    with tempfile.TemporaryDirectory() as tmp:
        cfg = spec.config(t, len(workers), pipeline, tmp, emulate_step_s, batch)
        driver = Driver(cfg, overwrite=True, display=Display(enabled=False), workers=workers,
                        rollout_workers=rollout_workers)
        group = ActorGroup(workers, cfg.fault_tolerance, "MCTS worker")
        pids = group.call_all("pid", [()] * len(workers))
        native = all(group.call_all("native", [()] * len(workers)))
        cpu0, busy0, wall0 = _proc_cpu_seconds(pids), _machine_busy_seconds(), time.perf_counter()
        driver.run()
        wall = time.perf_counter() - wall0
        cpu = _proc_cpu_seconds(pids) - cpu0
        busy = _machine_busy_seconds() - busy0
        row = read_metrics(tmp)[-1]
    seconds = np.asarray(row[mk.SEGMENTS_SECONDS])
    W = len(workers)
    gaps = worker_gaps(row[mk.SEGMENTS_WORKER], row[mk.SEGMENTS_RECEIVED],
                       row[mk.SEGMENTS_FINISHED])
    # the paper's iteration: rollout, search, training, broadcast (evaluation and validation,
    # which the paper's iteration doesn't have, are reported apart)
    validation_s = row[mk.TIME_VALIDATION_S]
    iteration_s = row[mk.TIME_ITERATION_S] - row[mk.TIME_EVAL_S] - validation_s
    return {
        "t": t, "workers": W, "pipeline": pipeline, "segments": len(seconds),
        "datagen_s": row[mk.TIME_SEARCH_S], "iteration_s": iteration_s,
        "segment_seconds": seconds.tolist(), "segment_release": row[mk.SEGMENTS_RELEASE],
        "ideal_s": float(max(seconds.max(), seconds.sum() / W)),
        "rollout_s": row[mk.TIME_ROLLOUT_S], "train_s": row[mk.TIME_TRAIN_S],
        "validation_s": validation_s,
        "broadcast_s": row[mk.TIME_BROADCAST_S], "handoff_s": row[mk.TIME_HANDOFF_S],
        # the part of Ray's overhead spent in the rollout + search phase (dispatch, results,
        # waits), beyond the best schedule of the measured compute
        "search_overhead_s": row[mk.TIME_SEARCH_OVERHEAD_S],
        "ray_overhead_s": row[mk.TIME_RAY_OVERHEAD_S],
        "search_env_steps": row[mk.ENV_STEPS_SEARCH],
        "worker_cpu_cores": cpu / wall, "machine_cpu_cores": busy / wall,
        "segment_batch": "auto" if batch is None else batch, "calls": row.get(mk.SEARCH_CALLS),
        "driver_busy_share": row.get(mk.SEARCH_DRIVER_BUSY_SHARE),
        # a worker's mean wait from the end of one segment to the start of its next one
        "worker_gap_s": float(np.mean(gaps)) if gaps else None,
        "driver_call_s": row.get(mk.SEARCH_DRIVER_CALL_S),
        "native": native,  # the search's C kernel on every worker
    }


def worker_gaps(worker: list[int], received: list[float], finished: list[float]) -> list[float]:
    """Each worker's waits between one segment's end and its next segment's start."""
    gaps = []
    for w in set(worker):
        spans = sorted((r, f) for i, r, f in zip(worker, received, finished) if i == w)
        gaps += [b[0] - a[1] for a, b in zip(spans, spans[1:])]
    return gaps


def _finish_rows(mode: str, env: str, runs: list[dict], scale: float = 1.0) -> list[dict]:
    """Speedups against the global sequential search (t = T, W = 1, same pipeline setting)."""
    rows = []
    T = max(r["t"] for r in runs)
    for r in runs:
        base = next((g for g in runs if g["t"] == T and g["workers"] == 1
                     and g["pipeline"] == r["pipeline"]), None)
        one = next((g for g in runs if g["t"] == r["t"] and g["workers"] == 1
                    and g["pipeline"] == r["pipeline"]
                    and g.get("segment_batch") == r.get("segment_batch")), None)
        # T1: the same segments on one worker, measured where that run exists, else their
        # total compute time
        sequential = one["datagen_s"] if one else sum(r["segment_seconds"])
        rows.append({
            "mode": mode, "env": env, "t": r["t"], "workers": r["workers"],
            "pipeline": r["pipeline"], "segments": r["segments"],
            "datagen_s": r["datagen_s"] / scale, "iteration_s": r["iteration_s"] / scale,
            "ideal_s": r["ideal_s"] / scale,
            "speedup_datagen": base["datagen_s"] / r["datagen_s"] if base else None,
            "speedup_iteration": base["iteration_s"] / r["iteration_s"] if base else None,
            # parallel efficiency T1 / (W x T_W)
            "efficiency": sequential / (r["workers"] * r["datagen_s"]),
            # how much longer each segment's own search took than on one worker: CPU
            # contention between the workers, which no scheduling can win back
            "segment_slowdown": (float(np.mean(r["segment_seconds"])
                                       / np.mean(one["segment_seconds"])) if one else None),
            # Ray's overhead (dispatch, transfers, broadcast, the learner's data fetch) does not
            # scale with the emulated physics: its share is taken of the scaled-back iteration.
            "ray_overhead_s": r["ray_overhead_s"],
            "ray_overhead_share": r["ray_overhead_s"] / (r["iteration_s"] / scale),
            # its two main parts (measured runs only)
            "search_overhead_s": r.get("search_overhead_s"), "handoff_s": r.get("handoff_s"),
            "search_env_steps": r["search_env_steps"],
            "cpu_cores": r.get("worker_cpu_cores"),
            "machine_cpu_cores": r.get("machine_cpu_cores"),
            "segment_batch": r.get("segment_batch", "auto"), "calls": r.get("calls"),
        })
    return rows


# ---------------------------------------------------------------------- the machine itself
def _timed_search(env_id: str, env_kwargs: dict, steps: int, settings, seed: int, barrier,
                  results):
    """One plain process (no Ray): set up, wait for the others, time one search of ``steps``."""
    from polish_dist.algorithm.envs.snapshot_env import SnapshotEnv
    from polish_dist.algorithm.policy import Policy
    from polish_dist.algorithm.segments import run_segment

    from polish_dist.runtime import one_torch_thread

    one_torch_thread()
    env = SnapshotEnv(env_id, env_kwargs=env_kwargs)
    env.reset(seed=seed)
    policy = Policy.create(env.observation_space, env.action_space, env_id, seed=seed).numpy()
    barrier.wait()
    began = time.perf_counter()
    run_segment(env.snapshot(), policy, steps, settings, seed, env=env)
    results.put(time.perf_counter() - began)


def machine_parallel_efficiency(env_id: str, env_kwargs: dict, processes: int,
                                steps: int = 64, settings=None) -> float:
    """The ceiling no scheduler can beat: the same search run alone, then in ``processes``
    plain processes at once (no Ray); alone / mean time when together. 1.0 means the cores are
    really independent; a shared VM's vCPUs often are not."""
    import multiprocessing as mp
    import queue

    from polish_dist.errors import PolishError
    from polish_dist.algorithm.search.settings import SearchConfig

    ctx = mp.get_context("spawn")  # no fork of a process that holds Ray's threads
    settings = settings or SearchConfig()

    def together(n: int) -> list[float]:
        barrier, results = ctx.Barrier(n), ctx.Queue()
        procs = [ctx.Process(target=_timed_search, args=(env_id, env_kwargs, steps, settings, 0,
                                                         barrier, results)) for _ in range(n)]
        for proc in procs:
            proc.start()
        times, deadline = [], time.monotonic() + 600
        try:
            while len(times) < n:
                try:
                    times.append(results.get(timeout=1.0))
                except queue.Empty:
                    failed = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                    if failed or time.monotonic() > deadline:
                        raise PolishError(f"machine check on {env_id}: a search process "
                                          f"{'exited with ' + str(failed) if failed else 'hung'}")
        finally:
            for proc in procs:
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.kill()
        return times

    alone = together(1)[0]
    return alone / float(np.mean(together(processes)))


# ---------------------------------------------------------------------- the three modes
def run_real(spec: SpeedupSpec, display: Display) -> tuple[list[dict], dict]:
    """Measured runs on this machine's cores: W = 1 (for every t) and each of ``spec.workers``;
    and, on a local instance, the machine's own parallel efficiency before and after them."""
    from polish_dist.distributed import actors
    from polish_dist.distributed.cluster import ray_session
    from polish_dist.distributed.group import ActorGroup

    with ray_session(spec.address) as started:
        cfg = spec.config(spec.t_values[0], max(spec.workers), True, "unused")
        pool = actors.mcts_actors(cfg, max(spec.workers))
        rollout = actors.rollout_actors(cfg, 1)
        ActorGroup(pool + rollout, cfg.fault_tolerance, "worker").wait_up()
        local = [W for W in spec.workers if W > 1 and started and W <= (os.cpu_count() or 1)]
        settings = cfg.search
        steps = min(64, spec.episode_steps)

        def machine(when: str) -> dict:
            out = {}
            for W in local:
                out[W] = machine_parallel_efficiency(spec.env, spec.env_kwargs, W, steps, settings)
                display.line(f"[machine] {W} plain processes, {when}: parallel efficiency "
                             f"{out[W]:.2f} (no Ray)")
            return out

        before = machine("before the runs")
        runs = []
        # t outermost: the runs that are compared (W against W = 1, pipelined against not)
        # follow one another, so their ratios are taken side by side rather than across
        # minutes of a shared machine's drift
        for t in spec.t_values:
            for W in sorted(set(spec.workers) | {1}):
                for pipeline, batch in itertools.product(spec.pipeline, spec.segment_batch):
                    r = measure(spec, t, pool[:W], rollout, pipeline, batch=batch)
                    runs.append(r)
                    display.line(f"[real] t={t} W={W} pipeline={pipeline} batch="
                                 f"{r['segment_batch']}: datagen {r['datagen_s']:.2f}s (ideal "
                                 f"{r['ideal_s']:.2f}s), iteration {r['iteration_s']:.2f}s, "
                                 f"{r['segments']} segments in {r['calls']} calls")
        after = machine("after the runs")
    return runs, {f"W={W}": [round(before[W], 3), round(after[W], 3)] for W in local}


def run_emulated(spec: SpeedupSpec, display: Display) -> tuple[list[dict], float]:
    """Measured runs on an emulated cluster; returns them and the calibrated physics step."""
    from polish_dist.algorithm.envs.emulated import calibrate_step_seconds
    from polish_dist.distributed import actors
    from polish_dist.distributed.cluster import emulated_cluster
    from polish_dist.distributed.group import ActorGroup

    step = spec.physics_step_s or calibrate_step_seconds(spec.env)
    emulate = step * spec.emulate_scale
    W_max = max(spec.emulated_workers)
    per_node = int(np.ceil(W_max / spec.emulated_nodes))
    display.line(f"[emulated] {spec.env}: physics {step * 1e6:.0f} us per env step "
                 f"{'(given)' if spec.physics_step_s else 'here'}; "
                 f"emulated step sleeps {emulate * 1e6:.0f} us (x{spec.emulate_scale:g}); "
                 f"{spec.emulated_nodes} nodes x {per_node} worker CPUs")
    runs = []
    with emulated_cluster(spec.emulated_nodes, per_node, head_cpus=1) as (cluster, _):
        cfg = spec.config(spec.t_values[0], W_max, True, "unused", emulate)
        cfg = cfg.replace(**{"run.address": cluster.address})
        pool = actors.mcts_actors(cfg, W_max, cpus=1.0)
        rollout = actors.rollout_actors(cfg, 1)
        ActorGroup(pool + rollout, cfg.fault_tolerance, "worker").wait_up()
        for W in sorted(set(spec.emulated_workers) | {1}):
            for t in spec.t_values:
                if (W == 1) != (t == spec.episode_steps):
                    # W = 1 only for the global sequential search (t = T; slow when emulated),
                    # and t = T only there (one segment can't use a second worker)
                    continue
                for batch in spec.segment_batch:
                    r = measure(spec, t, pool[:W], rollout, True, emulate, batch)
                    runs.append(r)
                    display.line(f"[emulated] t={t} W={W} batch={r['segment_batch']}: datagen "
                                 f"{r['datagen_s']:.2f}s (ideal {r['ideal_s']:.2f}s), "
                                 f"{r['segments']} segments in {r['calls']} calls, Ray "
                                 f"{r['ray_overhead_s']:.2f}s, workers used "
                                 f"{r['worker_cpu_cores']:.2f} cores, machine "
                                 f"{r['machine_cpu_cores']:.2f} cores, search loops "
                                 f"{'C' if r['native'] else 'Python'}")
    return runs, step


def _no_overhead_s(run: dict, workers: int, per_call: float = 0.0) -> float:
    """The search phase's best schedule: each segment (plus ``per_call``) starts once its start
    state exists (its release) on the first free of ``workers``."""
    from polish_dist.distributed.driver import release_schedule

    d = np.asarray(run["segment_seconds"]) + per_call
    return release_schedule(run["segment_release"], d, workers)


def fit_overheads(runs: list[dict]) -> tuple[float, float]:
    """Ray's cost in the search phase, from one-worker runs (where nothing hides it), fitted as
    ``datagen - best schedule of the measured compute = c0 + S * o``: a fixed cost per
    iteration ``c0`` (first dispatch, the last result's way back) and a cost per call ``o``
    (submitting, scheduling, transfers, the driver's bookkeeping). Least squares."""
    ones = [r for r in runs if r["workers"] == 1]
    if not ones:
        return 0.0, 0.0
    S = np.array([r["segments"] for r in ones], dtype=float)
    y = np.array([r["datagen_s"] - _no_overhead_s(r, 1) for r in ones])
    if len(ones) == 1 or np.ptp(S) == 0:
        return max(0.0, float(y.mean())), 0.0
    c0, o = np.linalg.lstsq(np.stack([np.ones_like(S), S], axis=1), y, rcond=None)[0]
    return max(0.0, float(c0)), max(0.0, float(o))


def predict(base: dict, workers: int, overheads: tuple[float, float]) -> dict:
    """The model for W workers, from one measured run's segment times (``base``): the segments
    (each plus the per-call cost) list-scheduled on W workers as their start states become
    available, plus the fixed cost; never faster than the driver can hand out calls one after
    another (S x o).
    The iteration adds the measured rollout (not hidden when not pipelined), training and
    broadcast. Weights go to each node once per iteration (~100 KB): not modelled."""
    c0, o = overheads
    seconds = np.asarray(base["segment_seconds"])
    S = len(seconds)
    datagen = c0 + max(_no_overhead_s(base, workers, o), S * o)
    rollout = base["rollout_s"] if not base["pipeline"] else 0.0
    iteration = datagen + rollout + base["train_s"] + base["broadcast_s"]
    return {"t": base["t"], "workers": workers, "pipeline": base["pipeline"], "segments": S,
            "datagen_s": datagen, "iteration_s": iteration, "segment_seconds": seconds.tolist(),
            "ideal_s": float(max(seconds.max(), seconds.sum() / workers)),
            "ray_overhead_s": datagen - _no_overhead_s(base, workers) + base["broadcast_s"],
            "segment_release": base["segment_release"],
            "search_env_steps": base["search_env_steps"]}


def run_model(spec: SpeedupSpec, real_runs: list[dict]) -> list[dict]:
    """Predictions for ``spec.model_workers`` from the real one-worker runs (pipelined where
    measured) and the overheads fitted on them, for each of ``spec.pipeline``: both schedules
    use the same measured segment times, so they differ only in when each segment may start."""
    overheads = fit_overheads(real_runs)
    preds = []
    for t in spec.t_values:
        ones = [r for r in real_runs if r["t"] == t and r["workers"] == 1]
        on = next((r for r in ones if r["pipeline"]), None)
        off = next((r for r in ones if not r["pipeline"]), None)
        for pipeline in spec.pipeline:
            base = on or off
            if not pipeline and on is not None:
                # every start state exists once the whole rollout (measured unpipelined where
                # it was, else the pipelined run's) is done
                base = dict(on, pipeline=False, segment_release=[0.0] * on["segments"],
                            rollout_s=(off or on)["rollout_s"])
            preds += [predict(base, W, overheads) for W in sorted(set(spec.model_workers) | {1})]
    return _finish_rows("model", spec.env, preds)


def model_check(runs: list[dict], overheads: tuple[float, float]) -> list[dict]:
    """The model fed with each emulated run's own segment times and the overheads measured on
    real compute, against the wall-clock the emulated cluster measured (emulated seconds)."""
    out = []
    for r in runs:
        if r["workers"] == 1:
            continue
        p = predict(r, r["workers"], overheads)
        out.append({"t": r["t"], "workers": r["workers"], "measured_datagen_s": r["datagen_s"],
                    "predicted_datagen_s": p["datagen_s"],
                    "error": (p["datagen_s"] - r["datagen_s"]) / r["datagen_s"]})
    return out


# ---------------------------------------------------------------------- the report
def check_start_states(spec: SpeedupSpec) -> dict[int, int]:
    """The start states each t gets from the trajectory every run will search (the same seed);
    a one-line refusal if some t has fewer than the most workers measured, because then the
    speedup says how short the trajectory is, not how well the search scales."""
    from polish_dist.errors import ConfigError
    from polish_dist.algorithm.learning.learner import run_policy
    from polish_dist.algorithm.envs import make_env
    from polish_dist.algorithm.rollout import rollout
    from polish_dist.algorithm.schedule import rollout_seed
    from polish_dist.algorithm.segments import start_indices

    cfg = spec.config(1, 1, True, "unused")
    env = make_env(cfg.env)
    policy = run_policy(cfg.policy, env, cfg.run.seed).numpy()
    lengths = [rollout(env, policy, 1, rollout_seed(spec.seed, 1, j)).length
               for j in range(spec.rollouts)]
    counts = {t: sum(len(start_indices(n, t)) for n in lengths) for t in spec.t_values}
    workers = max([*spec.workers, *(spec.emulated_workers if "emulated" in spec.modes else [])])
    short = [t for t, k in counts.items() if t < spec.episode_steps and k < workers]
    if short:
        t = short[-1]
        raise ConfigError(
            f"bench speedup: the policy's trajectory ends after {max(lengths)} of "
            f"{spec.episode_steps} steps, so t = {t} gives {counts[t]} start state(s) for up to "
            f"{workers} workers; pass a trained --policy, or --env-kwargs "
            "'{terminate_when_unhealthy: false}' for full-length trajectories")
    return counts


def run_speedup(spec: SpeedupSpec, display: Display | None = None) -> dict:
    display = display or Display()
    counts = check_start_states(spec)
    display.line(f"[speedup] {spec.env}: start states per t: "
                 + ", ".join(f"t={t}: {k}" for t, k in counts.items()))
    rows: list[dict] = []
    check: list[dict] = []
    notes = {}
    real: list[dict] = []
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    if "real" in spec.modes or "model" in spec.modes:  # the model is fed by the real runs
        real, notes["machine_parallel_efficiency"] = run_real(spec, display)
        (out / "runs_real.json").write_text(json.dumps(real))  # raw, to re-derive the report
        if "real" in spec.modes:
            rows += _finish_rows("real", spec.env, real)
        if "model" in spec.modes:
            rows += run_model(spec, real)
        notes["overheads_c0_s"], notes["overheads_per_call_s"] = fit_overheads(real)
    if "emulated" in spec.modes:
        emulated, step = run_emulated(spec, display)
        (out / "runs_emulated.json").write_text(json.dumps(emulated))
        rows += _finish_rows("emulated", spec.env, emulated, scale=spec.emulate_scale)
        check = model_check(emulated, fit_overheads(real) if real else fit_overheads(emulated))
        notes["calibrated_step_us"] = step * 1e6
        notes["emulate_scale"] = spec.emulate_scale
        notes["emulated_cpu_cores"] = {f"t={r['t']} W={r['workers']}": {
            "mcts_workers": round(r["worker_cpu_cores"], 2),
            "machine": round(r["machine_cpu_cores"], 2)} for r in emulated}
    return write_report(spec, rows, check, notes)


def _per_call(r: dict) -> str:
    calls = r.get("calls")
    if not calls:
        return "-"
    return f"{r['segments'] / calls:.1f} ({r.get('segment_batch', 'auto')})"


def write_report(spec: SpeedupSpec, rows: list[dict], check: list[dict], notes: dict) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "speedup.csv", rows, FIELDS)
    (out / "speedup.json").write_text(json.dumps(rows, indent=1))
    (out / "speedup_notes.json").write_text(json.dumps({"model_check": check, **notes},
                                                       indent=1))
    lines = ["| mode | t | W | pipelined | segments | data-gen (s) | ideal (s) | "
             "iteration (s) | speedup data-gen | speedup iteration | efficiency | "
             "segment time vs W=1 | Ray overhead share | segments per call |",
             "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
             "| ---: | ---: |"]

    def fmt(v, spec_=".2f"):
        return "-" if v is None else format(v, spec_)

    for r in rows:
        lines.append(f"| {r['mode']} | {r['t']} | {r['workers']} | {'yes' if r['pipeline'] else 'no'}"
                     f" | {r['segments']} | {fmt(r['datagen_s'])} | {fmt(r['ideal_s'])} | "
                     f"{fmt(r['iteration_s'])} | {fmt(r['speedup_datagen'], '.1f')} | "
                     f"{fmt(r['speedup_iteration'], '.1f')} | {fmt(r['efficiency'])} | "
                     f"{fmt(r['segment_slowdown'])} | {fmt(r['ray_overhead_share'], '.1%')} | "
                     f"{_per_call(r)} |")
    if check:
        lines += ["", "Model against the emulated cluster (its segment times, real overheads; "
                  "emulated seconds):", "",
                  "| t | W | measured data-gen (s) | predicted (s) | error |",
                  "| ---: | ---: | ---: | ---: | ---: |"]
        lines += [f"| {c['t']} | {c['workers']} | {c['measured_datagen_s']:.2f} | "
                  f"{c['predicted_datagen_s']:.2f} | {c['error']:+.1%} |" for c in check]
    if notes.get("machine_parallel_efficiency"):
        lines += ["", "The machine's own parallel efficiency (the same search in plain processes "
                  "at once, no Ray; before / after the runs): " + ", ".join(
                      f"{w}: {a:.2f} / {b:.2f}"
                      for w, (a, b) in notes["machine_parallel_efficiency"].items())]
    table = "\n".join(lines) + "\n"
    (out / "speedup.md").write_text(table)

    modes = sorted({r["mode"] for r in rows})
    fig, axes = plt.subplots(1, len(modes), figsize=(5.2 * len(modes), 4), squeeze=False)
    for ax, mode in zip(axes[0], modes):
        sel = [r for r in rows if r["mode"] == mode and r["pipeline"]]
        for W in sorted({r["workers"] for r in sel}):
            pts = sorted((r for r in sel if r["workers"] == W), key=lambda r: r["t"])
            t = [p["t"] for p in pts]
            line, = ax.plot(t, [p["datagen_s"] for p in pts], "o-", label=f"actual, W={W}")
            ax.plot(t, [p["ideal_s"] for p in pts], "--", color=line.get_color(), alpha=0.7,
                    label=f"ideal, W={W}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        # plain seconds at 1-2-5 steps: a panel may span less than a decade
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
        ts = sorted({r["t"] for r in sel})
        ax.set_xticks(ts)
        ax.set_xticklabels([str(v) for v in ts])
        ax.set_xlabel("segment length t")
        ax.set_ylabel("data generation per iteration (s)")
        ax.set_title(f"{spec.env}, {mode}", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Figure 3c: time to generate the search data (actual vs ideal = one segment)")
    fig.tight_layout()
    fig.savefig(out / "speedup.png", dpi=120)
    plt.close(fig)
    return {"rows": rows, "table": table, "png": out / "speedup.png", "check": check}
