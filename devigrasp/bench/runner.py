"""Run a grid of benchmark episodes: serially, on a local process pool, or as Ray tasks.

``run_bench`` plans the episodes of a ``BenchConfig`` (one per key: policy, level, terrain,
object set, seed, index), skips those already in ``DIR/episodes.jsonl``, runs the rest and
appends each record as it finishes (``store.ResultStore``), then writes the report. Every
backend runs the same function, ``execute``, on the same ``EpisodeSpec``, so records are the
same whichever backend ran them (wall times aside).

- serial (``workers=1``): in this process.
- process pool (``workers=N``): N long-lived worker processes, started with the
  ``forkserver`` method (``spawn`` where there is none) so that no PyBullet client is ever
  forked mid-use. A worker imports the episode function once and runs episodes one at a
  time, so module-level caches (a ``World`` per configuration, say) live across episodes. A
  worker that dies (a segfault in PyBullet) costs only its current episode, recorded as
  ``worker_died``; a fresh worker takes its place.
- Ray (``ray="auto"`` or an address): the same ``execute`` as Ray tasks (``pip install -e
  ".[ray]"``); the episode function's module must be importable on the cluster's nodes.

An exception inside the episode function becomes an errored record (``error: true``,
``failure_reason: "error:<ExceptionType>"``, message and traceback under ``extra``) and the
run goes on. On Ctrl-C or SIGTERM the finished episodes are already on disk and the workers
stop; rerunning the same command resumes.

Scripts that call ``run_bench`` with workers must guard their entry point with
``if __name__ == "__main__":`` (workers import the main module, as with ``spawn``).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import multiprocessing as mp
import os
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from . import checkpoints as _checkpoints
from .checkpoints import default_checkpoint, shipped_models
from .metrics import summarize
from .pose import POSE_FIELDS
from .progress import Progress, cell_of
from .spec import (
    DEFAULT_EPISODE_FN,
    DEFAULT_MAX_STEPS,
    BenchConfigError,
    BenchError,
    EpisodeFunctionError,
    EpisodeResult,
    EpisodeSpec,
    ObjectEntry,
    canonical_objects,
    check_choice,
    check_policy,
    check_user_objects,
    episode_fn_path,
    episode_seed,
    is_learned,
    object_entries,
    object_order,
    objects_label,
    split_levels,
    tma_problem,
    valid_levels,
    valid_motions,
    valid_terrains,
)
from .store import EPISODES_FILE, PACKED_FILE, ResultStore, read_records, update_run_json

RAY_HINT = 'Ray is not installed; install the extra with: pip install -e ".[ray]"'
_MESSAGE_CHARS = 500


# ------------------------------------------------------------------------------------ config


def _names(value: str | Iterable[str], what: str) -> tuple[str, ...]:
    items = value.split(",") if isinstance(value, str) else list(value)
    out = tuple(dict.fromkeys(str(v).strip() for v in items if str(v).strip()))
    if not out:
        raise BenchConfigError(f"no {what} given")
    return out


@dataclass(frozen=True)
class BenchConfig:
    """An episode grid, validated at construction (a ``BenchConfigError`` lists the valid choices).

    policies, levels, terrains: names (a comma-separated string is split). objects:
    ``"seen"``, ``"unseen"`` or a path to a .urdf/.obj/.stl file or a directory of them
    (stored absolute). episodes: episodes per (policy, level, terrain, seed) cell. seeds:
    ints (or ``"0,1,2"``). max_steps: episode limit [high-level steps]. checkpoints:
    ``{policy: path}`` for the learned policies (``teacher``, ``student``,
    ``student-<variant>``), each required, and for ``tma`` its ``.onnx`` (default the shipped one). videos: the first ``videos`` indices of each
    cell record a video. episode_fn: ``module:function`` of the episode function. motions:
    table motions (``static``, ``dq1``, ``dq2``), another dimension of the grid.
    """

    policies: tuple[str, ...]
    levels: tuple[str, ...]
    terrains: tuple[str, ...] = ("flat",)
    objects: str = "seen"
    episodes: int = 10
    seeds: tuple[int, ...] = (0,)
    max_steps: int = DEFAULT_MAX_STEPS
    checkpoints: Mapping[str, str] = field(default_factory=dict)
    videos: int = 0
    episode_fn: str = DEFAULT_EPISODE_FN
    motions: tuple[str, ...] = ("static",)

    def __post_init__(self) -> None:
        put = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 - frozen
        put("policies", tuple(check_policy(p) for p in _names(self.policies, "policy")))
        levels = valid_levels()
        given = split_levels(self.levels) if isinstance(self.levels, str) else self.levels
        put("levels", tuple(dict.fromkeys(check_level(v, levels) for v in _names(given, "level"))))
        terrains = valid_terrains()
        put("terrains", tuple(check_choice("terrain", v, terrains) for v in _names(self.terrains, "terrain")))
        put("objects", canonical_objects(self.objects))
        motions = valid_motions()
        put("motions", tuple(dict.fromkeys(check_choice("motion", v, motions) for v in _names(self.motions, "motion"))))
        moving = [m for m in self.motions if m != "static"]
        hilly = [t for t in self.terrains if t not in ("flat", "rough")]
        if moving and hilly:
            raise BenchConfigError(f"a moving table ({', '.join(moving)}) needs flat or rough ground; "
                                   f"drop {', '.join(hilly)} or run it with --motion static")
        try:
            seeds = tuple(dict.fromkeys(int(s) for s in _names(
                [str(s) for s in self.seeds] if not isinstance(self.seeds, str) else self.seeds, "seed")))
        except ValueError as exc:
            raise BenchConfigError(f"seeds must be integers, got {self.seeds!r}") from exc
        if any(s < 0 for s in seeds):
            raise BenchConfigError(f"seeds must be ≥ 0, got {seeds}")
        put("seeds", seeds)
        for name, low in (("episodes", 1), ("max_steps", 1), ("videos", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise BenchConfigError(f"{name} must be an integer ≥ {low}, got {value!r}")
        checkpoints = {str(k): str(Path(v).expanduser().resolve()) for k, v in dict(self.checkpoints).items()}
        learned = [p for p in self.policies if is_learned(p)]
        takes = learned + [p for p in self.policies if p == "tma"]
        for policy in checkpoints:
            if policy not in takes:
                raise BenchConfigError(f"--checkpoint given for {policy!r}, which is not a learned policy of this "
                                       f"run; learned policies here: {', '.join(takes) or 'none'}")
        if "tma" in self.policies:
            problem = tma_problem(checkpoints.get("tma"))
            if problem:
                raise BenchConfigError(problem)
        for policy in learned:
            shipped = default_checkpoint(policy)
            if policy not in checkpoints and shipped is not None:
                checkpoints[policy] = str(shipped)
            if policy not in checkpoints:
                raise BenchConfigError(f"policy {policy!r} is learned and needs --checkpoint PATH "
                                       f"(or --checkpoint {policy}=PATH); shipped checkpoints "
                                       f"in {_checkpoints.MODELS_DIR}: {', '.join(shipped_models()) or 'none'}")
            if not Path(checkpoints[policy]).exists():
                raise BenchConfigError(f"checkpoint of {policy!r} not found: {checkpoints[policy]}")
        put("checkpoints", checkpoints)
        if learned and self.episode_fn == DEFAULT_EPISODE_FN and importlib.util.find_spec("torch") is None:
            # fail here, before any episode: an errored record would count as done on resume
            verb = "needs" if len(learned) == 1 else "need"
            raise BenchConfigError(f"{', '.join(learned)} {verb} torch, which is not installed: pip install -e '.[learn]'")
        if ":" not in self.episode_fn:
            raise BenchConfigError(f"episode_fn must be 'module:function', got {self.episode_fn!r}")

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "checkpoints": dict(self.checkpoints)}

    def fixed_settings(self) -> dict[str, Any]:
        """Settings an episode depends on beyond its key: fixed for a results folder."""
        return {"episode_fn": episode_fn_path(self.episode_fn), "max_steps": self.max_steps,
                **{f"checkpoint[{p}]": c for p, c in self.checkpoints.items()}}


def plan_episodes(config: BenchConfig, out: str | os.PathLike | None = None) -> list[tuple[EpisodeSpec, ObjectEntry]]:
    """Every episode of the grid with its object, terrain-major (a worker's cached world is
    reused as long as possible). ``out``: the results folder, for video paths."""
    entries = object_entries(config.objects)
    orders = {seed: object_order(len(entries), config.objects, seed) for seed in config.seeds}
    plan = []
    for terrain in config.terrains:
        for motion in config.motions:
            for policy in config.policies:
                for level in config.levels:
                    for seed in config.seeds:
                        for index in range(config.episodes):
                            entry = entries[orders[seed][index % len(entries)]]
                            video = None
                            if index < config.videos and out is not None:
                                tag = "" if motion == "static" else f"_{motion}"
                                name = (f"{policy}_{level}_{terrain}{tag}_{objects_label(config.objects)}"
                                        f"_s{seed}_e{index:04d}.mp4")
                                video = str(Path(out).resolve() / "videos" / name)
                            plan.append((EpisodeSpec(
                                policy=policy, level=level, terrain=terrain, objects=config.objects,
                                object=entry.name, seed=seed, index=index,
                                episode_seed=episode_seed(terrain, config.objects, seed, index),
                                max_steps=config.max_steps, checkpoint=config.checkpoints.get(policy),
                                video_path=video, motion=motion), entry))
    return plan


# ----------------------------------------------------------------------------------- execute


@lru_cache(maxsize=8)
def load_episode_fn(path: str) -> Callable[[EpisodeSpec], EpisodeResult]:
    """Import ``module:function``; ``EpisodeFunctionError`` says clearly what is missing."""
    module_name, _, attr = episode_fn_path(path).partition(":")
    if not module_name or not attr:
        raise EpisodeFunctionError(f"episode function must be 'module:function', got {path!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            hint = (" (the real episode function, devigrasp/bench/episode.py, is not in this checkout yet)"
                    if path == DEFAULT_EPISODE_FN else "")
            raise EpisodeFunctionError(f"episode function {path!r} is not available: no module {exc.name!r}"
                                       f"{hint}; name another with --episode-fn MODULE:FUNCTION") from exc
        raise EpisodeFunctionError(f"importing episode function {path!r} failed: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - any import-time failure, reported with its cause
        raise EpisodeFunctionError(f"importing episode function {path!r} failed: "
                                   f"{type(exc).__name__}: {exc}") from exc
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise EpisodeFunctionError(f"module {module_name!r} has no episode function {attr!r}")
    return fn


def _base_record(spec: EpisodeSpec, entry: ObjectEntry) -> dict[str, Any]:
    return {"key": spec.key, **spec.to_dict(), "category": entry.category, "split": entry.split}


def error_record(spec: EpisodeSpec, entry: ObjectEntry, reason: str, message: str,
                 wall_time_s: float = 0.0, tb: str | None = None) -> dict[str, Any]:
    """The record of an episode that produced no usable result."""
    extra = {"message": message[:_MESSAGE_CHARS]}
    if tb:
        extra["traceback"] = tb[-4000:]
    return {**_base_record(spec, entry), "success": False, "steps": 0, "failure_reason": reason,
            "as_l1": None, "wall_time_s": wall_time_s, "timings": {}, "extra": extra, "error": True}


def execute(fn: Callable[[EpisodeSpec], EpisodeResult], spec: EpisodeSpec, entry: ObjectEntry) -> dict[str, Any]:
    """Run one episode and return its JSON-able record; never raises for the episode's faults."""
    t0 = time.perf_counter()
    try:
        res = fn(spec)
        if not isinstance(res, EpisodeResult):
            raise TypeError(f"the episode function returned {type(res).__name__}, not EpisodeResult")
        if not 0 <= int(res.steps) <= spec.max_steps:
            raise ValueError(f"steps {res.steps} outside [0, max_steps={spec.max_steps}]")
        wall = time.perf_counter() - t0
        record = {
            **_base_record(spec, entry),
            "object": res.object or spec.object,
            "category": res.category or entry.category,
            "split": res.split or entry.split,
            "success": bool(res.success), "steps": int(res.steps), "failure_reason": res.failure_reason,
            "as_l1": None if res.as_l1 is None else float(res.as_l1),
            "wall_time_s": float(res.wall_time_s if res.wall_time_s is not None else wall),
            "timings": {str(k): float(v) for k, v in res.timings.items()},
            "extra": dict(res.extra), "error": False,
            **_pose_fields(res),
            "phase_steps": None if res.phase_steps is None else {str(k): int(v) for k, v in res.phase_steps.items()},
            "one_shot": None if res.one_shot is None else bool(res.one_shot),
        }
        _check_json(record)
        return record
    except Exception as exc:  # noqa: BLE001 - QP failure, NaN, PyBullet error: recorded, run goes on
        return error_record(spec, entry, f"error:{type(exc).__name__}", f"{type(exc).__name__}: {exc}",
                            time.perf_counter() - t0, traceback.format_exc())


def check_level(value: str, levels: Sequence[str]) -> str:
    """A level's name: one of ``levels``, or a custom ``k=v,…`` level (``perception.parse_level``)
    in its canonical form (a named level's name when it equals one)."""
    if "=" not in value:
        return check_choice("level", value, levels)
    from perception.degrade import get_level, level_name  # noqa: PLC0415 - perception is slow to import

    try:
        return level_name(get_level(value))
    except (ValueError, TypeError) as exc:
        raise BenchConfigError(str(exc)) from None


def _pose_fields(res: EpisodeResult) -> dict[str, Any]:
    """The result's ``POSE_FIELDS`` as JSON numbers (``null`` where not measured)."""
    out: dict[str, Any] = {}
    for k in POSE_FIELDS:
        v = getattr(res, k)
        out[k] = None if v is None else int(v) if k == "commits" else float(v)
    return out


def _check_json(record: Mapping[str, Any]) -> None:
    json.dumps(record, allow_nan=False)  # ValueError on NaN, TypeError on arrays etc.


def execute_by_path(fn_path: str, spec: EpisodeSpec, entry: ObjectEntry) -> dict[str, Any]:
    """``execute`` with the function imported (once per process) by path: what workers run."""
    try:
        fn = load_episode_fn(fn_path)
    except EpisodeFunctionError as exc:
        return error_record(spec, entry, "error:EpisodeFunctionError", str(exc))
    return execute(fn, spec, entry)


# ----------------------------------------------------------------------------------- backends

Task = tuple[EpisodeSpec, ObjectEntry]


def _serial(tasks: Sequence[Task], fn_path: str) -> Iterator[dict[str, Any]]:
    fn = load_episode_fn(fn_path)
    for spec, entry in tasks:
        yield execute(fn, spec, entry)


def _mp_context():
    methods = mp.get_all_start_methods()
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["devigrasp.bench.runner"])
        return ctx
    return mp.get_context("spawn")


def _worker_main(conn, fn_path: str, environ: dict[str, str]) -> None:
    """A pool worker: import the episode function once, then run tasks until told to stop.

    environ: the parent's environment when it started this worker. A forkserver child would
    otherwise inherit the forkserver's, frozen when the first pool of the process started.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _die_with_parent()
    os.environ.clear()
    os.environ.update(environ)
    try:
        fn = load_episode_fn(fn_path)
    except EpisodeFunctionError as exc:
        conn.send(("fatal", str(exc)))
        return
    try:
        conn.send(("ready", os.getpid()))
        while (task := conn.recv()) is not None:
            conn.send(("result", execute(fn, *task)))
    except (EOFError, OSError):  # the parent is gone
        return


def _die_with_parent() -> None:
    """Linux: SIGKILL this worker when the process that forked it (the forkserver, which
    exits with the bench) dies, rather than finishing an episode nobody will record."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes  # noqa: PLC0415

            ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


class _Worker:
    """One long-lived worker process and the task it runs (``None`` when idle)."""

    def __init__(self, ctx, fn_path: str):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, fn_path, dict(os.environ)), daemon=True,
                                name="devigrasp-bench-worker")
        self.proc.start()
        child.close()
        self.ready = False
        self.task: Task | None = None

    def send(self, task: Task) -> bool:
        try:
            self.conn.send(task)
        except OSError:  # it died; the caller sees that through its sentinel
            return False
        self.task = task
        return True

    def messages(self) -> Iterator[tuple[str, Any]]:
        try:
            while self.conn.poll():
                yield self.conn.recv()
        except (EOFError, OSError):
            return

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass


def _describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _pool(tasks: Sequence[Task], fn_path: str, workers: int) -> Iterator[dict[str, Any]]:
    """Records of ``tasks`` run on ``workers`` long-lived processes, in completion order."""
    ctx = _mp_context()
    pending = deque(tasks)
    pool = [_Worker(ctx, fn_path) for _ in range(min(workers, len(pending)))]
    try:
        while pending or any(w.task for w in pool):
            for w in pool:
                if w.task is None and pending and w.send(pending[0]):
                    pending.popleft()
            wait([w.conn for w in pool] + [w.proc.sentinel for w in pool])
            for i, w in enumerate(pool):
                for kind, payload in w.messages():
                    if kind == "fatal":
                        raise EpisodeFunctionError(f"in a worker process: {payload}")
                    if kind == "ready":
                        w.ready = True
                    elif kind == "result":
                        w.task = None
                        yield payload
                if w.proc.is_alive():
                    continue
                w.proc.join()
                if not w.ready:
                    raise BenchError(f"a worker process failed to start ({_describe_exit(w.proc.exitcode)}); "
                                     "its error is printed above")
                if w.task is not None:
                    spec, entry = w.task
                    yield error_record(spec, entry, "worker_died",
                                       f"the worker process running it died ({_describe_exit(w.proc.exitcode)})")
                w.conn.close()
                pool[i] = _Worker(ctx, fn_path)
    finally:
        for w in pool:
            w.stop()
        deadline = time.monotonic() + 2.0
        for w in pool:
            w.proc.join(max(0.0, deadline - time.monotonic()) if w.task is None else 0.0)
            if w.proc.is_alive():
                w.proc.terminate()
                w.proc.join(1.0)
            w.conn.close()


def _import_ray():
    try:
        import ray  # noqa: PLC0415
    except ImportError as exc:
        raise BenchConfigError(RAY_HINT) from exc
    return ray


def _ray(tasks: Sequence[Task], fn_path: str, address: str, max_in_flight: int | None) -> Iterator[dict[str, Any]]:
    ray = _import_ray()
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=None if address in ("auto", "local") else address, log_to_driver=False,
                 include_dashboard=False)
    remote = ray.remote(num_cpus=1)(execute_by_path)
    limit = max_in_flight or max(1, int(ray.cluster_resources().get("CPU", 1)))
    pending = deque(tasks)
    running: dict[Any, Task] = {}
    try:
        while pending or running:
            while pending and len(running) < limit:
                task = pending.popleft()
                running[remote.remote(fn_path, *task)] = task
            (done,), _ = ray.wait(list(running), num_returns=1)
            spec, entry = running.pop(done)
            try:
                yield ray.get(done)
            except ray.exceptions.RayError as exc:  # the worker died, a node was lost, …
                yield error_record(spec, entry, "worker_died", f"{type(exc).__name__}: {exc}")
    finally:
        for ref in running:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


# ------------------------------------------------------------------------------------ driver


@dataclass
class BenchOutcome:
    """What ``run_bench`` did: episodes planned, already done (skipped), run now, errored now."""

    out: Path
    planned: int
    skipped: int
    ran: int
    errors: int
    rows: list[dict[str, Any]]
    wall_time_s: float


def run_bench(config: BenchConfig, out: str | os.PathLike, *, workers: int = 1, ray: str | None = None,
              quiet: bool = False, report: bool = True, failure_videos: int = 0) -> BenchOutcome:
    """Run the episodes of ``config`` not yet in ``out`` and write the report.

    workers: 1 runs in this process, N > 1 on N worker processes, 0 on ``os.cpu_count()``;
    with ``ray`` it caps the tasks in flight (default: the cluster's CPUs). ray: ``"auto"``
    (connect to a running cluster or start a local one) or a cluster address. quiet: no
    progress bar. report: write summary, table and plots at the end (``report.write_report``).
    failure_videos: then film up to that many failed episodes per cell that have no video
    yet, by running them again with a video (``bench.videos``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    if workers < 0:
        raise BenchConfigError(f"workers must be ≥ 0, got {workers}")
    if failure_videos < 0:
        raise BenchConfigError(f"failure_videos must be ≥ 0, got {failure_videos}")
    in_flight = workers if workers > 1 else None  # Ray: the cluster's CPUs unless capped
    workers = workers or os.cpu_count() or 1
    if ray is not None:
        _import_ray()
    load_episode_fn(config.episode_fn)  # fail before anything is written
    plan = plan_episodes(config, out)
    check_user_objects(tuple(dict.fromkeys(entry for _, entry in plan)))
    planned_keys = {spec.key for spec, _ in plan}
    has_records = (out / EPISODES_FILE).exists() or (out / PACKED_FILE).exists()
    finished = [r for r in read_records(out) if r["key"] in planned_keys] if has_records else []
    if plan and len(finished) == len(planned_keys) and not failure_videos:
        # nothing to run: the folder stays as it is (an archived one packed, run.json as it was)
        update_run_json(out, config.fixed_settings(), None)
        return _finish(config, out, finished, len(plan), 0, 0, report, t0)
    with ResultStore(out) as store:
        update_run_json(out, config.fixed_settings(), {
            "config": config.to_dict(), "workers": workers, "ray": ray, "episodes_planned": len(plan)})
        if store.torn_bytes and not quiet:
            print(f"dropped a torn last line ({store.torn_bytes} bytes) of {store.path}, left by an interrupted "
                  "run; that episode runs again", file=sys.stderr)
        todo = [(spec, entry) for spec, entry in plan if spec.key not in store.keys]
        done = [r for r in store.records if r["key"] in planned_keys]
        if config.videos:
            (out / "videos").mkdir(exist_ok=True)
        records = _records(todo, config.episode_fn, workers, ray, in_flight)
        errors = 0
        bar = Progress(len(todo), (cell_of(spec.to_dict()) for spec, _ in plan), done, quiet=quiet)
        previous = _sigterm_as_interrupt()
        try:
            for record in records:
                store.append(record)
                done.append(record)
                errors += bool(record["error"])
                bar.add(record)
        except KeyboardInterrupt:
            print(f"\ninterrupted: {len(done)} of {len(plan)} episodes are in {store.path}; run the same command "
                  "again to resume", file=sys.stderr)
            raise
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            bar.close()
            records.close()  # stops the workers
    if failure_videos:
        _film_failures(plan, done, out, config.episode_fn, failure_videos, workers, ray, in_flight, quiet)
    return _finish(config, out, done, len(plan), len(todo), errors, report, t0)


def _finish(config: BenchConfig, out: Path, done, planned: int, ran: int, errors: int, report: bool,
            t0: float) -> BenchOutcome:
    """Summary rows of the finished episodes, and the report when asked."""
    rows = summarize(done, {"policy": config.policies, "level": config.levels, "terrain": config.terrains,
                            "motion": config.motions})
    if report:
        from .report import write_report  # noqa: PLC0415 - matplotlib only when reporting

        write_report(out, quiet=True)
    return BenchOutcome(out, planned, planned - ran, ran, errors, rows, time.perf_counter() - t0)


def _records(tasks: Sequence[Task], fn_path: str, workers: int, ray: str | None,
             in_flight: int | None) -> Iterator[dict[str, Any]]:
    """Records of ``tasks`` on the backend ``run_bench`` was given, in completion order."""
    if ray is not None:
        return _ray(tasks, fn_path, ray, in_flight)
    if workers > 1 and len(tasks) > 1:
        return _pool(tasks, fn_path, workers)
    return _serial(tasks, fn_path)


def _film_failures(plan: Sequence[Task], records: Sequence[Mapping[str, Any]], out: Path, fn_path: str,
                   per_cell: int, workers: int, ray: str | None, in_flight: int | None, quiet: bool) -> None:
    """Run the failed episodes ``videos.failure_replays`` picks again with a video on; each
    replay is noted in ``videos.REPLAYS_FILE``, with a warning where it did not end as recorded."""
    from . import videos  # noqa: PLC0415

    tasks = videos.failure_replays(plan, records, out, per_cell)
    if not tasks:
        return
    originals = {r["key"]: r for r in records}
    (out / "videos").mkdir(exist_ok=True)
    bar = Progress(len(tasks), (cell_of(spec.to_dict()) for spec, _ in tasks), quiet=quiet, desc="videos")
    replays = _records(tasks, fn_path, workers, ray, in_flight)
    previous = _sigterm_as_interrupt()
    try:
        for replay in replays:
            entry = videos.replay_entry(originals[replay["key"]], replay, out)
            videos.append_replay(out, entry)
            bar.add(replay)
            if not entry["reproduced"] and not quiet:
                print(f"the replay of {replay['key']} for its video ended otherwise than the recorded episode "
                      f"(success {entry['success']}, {entry['steps']} steps, {entry['failure_reason']})",
                      file=sys.stderr)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        bar.close()
        replays.close()


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _sigterm_as_interrupt():
    """SIGTERM (``kill PID``, a scheduler's stop) ends a run as Ctrl-C does: the finished
    episodes are on disk and the workers are stopped. Without it a terminated bench left its
    forkserver and a worker running an episode nobody would record. Returns the previous
    handler (None off the main thread, where signals cannot be handled)."""
    import threading  # noqa: PLC0415

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_interrupt)


def run_specs(specs: Iterable[Task], episode_fn: str = DEFAULT_EPISODE_FN, workers: int = 1) -> list[dict[str, Any]]:
    """Records of some planned episodes, in completion order, nothing written (tests, tools)."""
    tasks = list(specs)
    records = _pool(tasks, episode_fn, workers) if workers > 1 else _serial(tasks, episode_fn)
    return list(records)


