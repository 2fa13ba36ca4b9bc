"""In-silico studies: the protocol for N simulated subjects, in parallel, and parameter grids.

Each job is one whole session of one simulated subject, written to the same session folders
a human session writes (``<out>/subjects/<ID>/sessions/...``). Jobs run on a
``concurrent.futures`` executor: local processes by default, or a Dask cluster
(``--dask ADDRESS``) through ``distributed.Client.get_executor()``.

Stopping and resuming: ``<out>/plan.json`` holds every job before the first one runs, and
``<out>/progress.jsonl`` one line per finished session. A stop signal (Ctrl-C at the terminal
reaches the workers too; SIGTERM or SIGHUP to the study is passed on to them) cancels every
job not started, waits for the running sessions to close their files incomplete, and raises
``StudyStopped`` naming what is done; ``xrm-teleop study --resume OUT`` runs the jobs that did
not complete, with the same seeds, into the same folder (``run_planned``).

No signal reaches a Dask worker, and Dask cannot stop a task it has started: the stop is
also written to ``<out>/stop.json``, which every job looks for before it starts and, while its
session runs, every ``StopFile.POLL_S`` (``SessionOptions.stop_check``): its session then
closes incomplete as for a signal. A Dask run's jobs are not cancelled (a cancelled running
task would go on unseen): the queued ones end at once without starting.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import itertools
import json
import math
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from xrm_teleop import stops
from xrm_teleop.assets import SUBJECTS_DIR as REPO_SUBJECTS
from xrm_teleop.config import from_mapping, to_mapping
from xrm_teleop.durable import atomic_write
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.experiment.folders import claim_out_dir
from xrm_teleop.experiment.lifetime import die_with_parent, exit_if_orphaned
from xrm_teleop.experiment.protocol import Protocol, with_task_seconds
from xrm_teleop.paper import BLIND_TASKS, TASK_PREDICTIVE, TASK_REACTIVE, TASK_TUNED

if TYPE_CHECKING:
    from xrm_teleop.subject import SubjectProfile

DEFAULT_PROFILES = tuple(f"sim-{i:02d}" for i in range(1, 6))


@dataclass(frozen=True)
class Job:
    """One simulated subject's session (picklable: sent to worker processes)."""

    subject: str
    profile_path: str
    out_dir: str
    seed: int
    protocol: dict[str, Any]  # Protocol as plain data
    task_seconds: float | None = None
    rerun: bool = True
    label: str = ""  # grid point
    live_url: str = ""  # stream this session to the rerun viewer at this gRPC URL (--live)
    stop_file: str = ""  # the run's stop.json (set by run_planned)


class JobNotStarted(Exception):
    """A job a worker took after the study began stopping: it never ran."""


class StopFile:
    """``<out>/stop.json``: written by the study when it is stopped; a job's stop check.
    Calling it gives the stop's signal number, or None; it looks at the disk at most every
    ``POLL_S`` (the session calls it every tick)."""

    POLL_S = 0.2

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._next = 0.0
        self._signum: int | None = None

    def __call__(self) -> int | None:
        now = time.monotonic()
        if self._signum is None and now >= self._next:
            self._next = now + self.POLL_S
            with contextlib.suppress(OSError, ValueError, TypeError, KeyError):
                self._signum = int(json.loads(self.path.read_bytes())["signum"])
        return self._signum

    def write(self, signum: int) -> None:
        """The stop, for every job that looks (never raises: the stop goes on regardless)."""
        with contextlib.suppress(OSError):
            body = {"signal": stops.signal_name(signum), "signum": int(signum)}
            atomic_write(self.path, (json.dumps(body) + "\n").encode())

    def clear(self) -> None:
        """A resumed run starts unstopped."""
        self.path.unlink(missing_ok=True)


PLAN_FILE = "plan.json"
PROGRESS_FILE = "progress.jsonl"
RESUME_FILE = "resume.txt"
STOP_FILE = "stop.json"  # a stop, for workers no signal reaches (Dask)
STOP_WAIT_S = 20.0  # after a stop, the running sessions get this long to close their files


class StudyStopped(stops.Stopped):
    """A study or power run stopped by a signal: what is done, what the stop closed
    incomplete, what never ran (names), and the folder it resumes from."""

    def __init__(
        self,
        signum: int,
        finished: list[str],
        interrupted: list[str],
        not_started: list[str],
        command: str = "study",
        out: Path | None = None,
    ) -> None:
        super().__init__(signum)
        self.finished, self.interrupted, self.not_started = finished, interrupted, not_started
        self.command, self.out = command, out

    def summary(self, what: str = "sessions") -> str:
        total = len(self.finished) + len(self.interrupted) + len(self.not_started)
        lines = [
            f"{self.command} stopped by {stops.signal_name(self.signum)}: "
            f"{len(self.finished)} of {total} {what} complete"
            + (f" ({', '.join(self.finished)})" if self.finished else "")
        ]
        if self.interrupted:
            lines.append(f"closed incomplete, their ticks kept: {', '.join(self.interrupted)}")
        if self.not_started:
            lines.append(f"not started: {', '.join(self.not_started)}")
        return "\n".join(lines)


def is_local(executor: cf.Executor) -> bool:
    return isinstance(executor, cf.ProcessPoolExecutor)


def forward_stop(executor: cf.Executor) -> None:
    """Pass a stop on to the local workers: a SIGTERM or SIGHUP to the study alone does not
    reach them (a terminal's Ctrl-C does; a second stop is only noted there)."""
    for proc in list((getattr(executor, "_processes", None) or {}).values()):
        with contextlib.suppress(OSError, AttributeError, ValueError):
            os.kill(proc.pid, signal.SIGTERM)


def stop_futures(executor: cf.Executor, futures: Iterable[cf.Future]) -> None:
    """After a stop (``stop.json`` written): cancel what has not started, stop the workers'
    sessions, and wait (up to ``STOP_WAIT_S``) for them to close their files. On Dask nothing
    is cancelled before the wait: its futures cannot tell a running job from a queued one, and
    a cancelled running job would close its session unseen; the queued ones end at once."""
    futures = list(futures)
    if is_local(executor):
        for fut in futures:
            fut.cancel()
        forward_stop(executor)
    cf.wait([f for f in futures if not f.done()], timeout=STOP_WAIT_S)
    for fut in futures:
        fut.cancel()


def finished_value(fut: cf.Future) -> Any:
    """A future's result if it finished with one, else None (never blocks)."""
    if fut.done() and not fut.cancelled() and fut.exception() is None:
        return fut.result()
    return None


# ---- the plan and its progress (resuming) -----------------------------------------------
def write_plan(out: Path, plan: dict[str, Any]) -> None:
    """``<out>/plan.json``: everything ``--resume`` needs, written before any job runs."""
    Path(out).mkdir(parents=True, exist_ok=True)
    atomic_write(Path(out) / PLAN_FILE, (json.dumps(plan, indent=1) + "\n").encode())


MAX_PLAN_BYTES = 256 << 20  # a grid of thousands of jobs, each with its protocol


def read_plan(out: Path, command: str) -> dict[str, Any]:
    """The plan of the ``command`` run in ``out``; ConfigError naming what is wrong."""
    from xrm_teleop.reading import read_capped

    if not Path(out).is_dir():
        raise ConfigError(f"--resume {out}: not a folder: give the --out folder of a {command}")
    path = Path(out) / PLAN_FILE
    hint = f"no {PLAN_FILE} there: give the --out folder of an earlier `xrm-teleop {command}`"
    try:
        plan = json.loads(read_capped(path, "plan", MAX_PLAN_BYTES, missing_hint=hint))
    except ValueError as exc:
        raise ConfigError(f"--resume {out}: cannot read {path.name} ({exc})") from None
    if not isinstance(plan, dict) or plan.get("command") != command:
        made_by = plan.get("command") if isinstance(plan, dict) else None
        raise ConfigError(f"--resume {out}: that folder is from `{made_by}`, not `{command}`")
    return plan


def record_progress(out: Path, entry: dict[str, Any]) -> None:
    """One finished job as one line of ``<out>/progress.jsonl`` (fsynced: it outlives a kill)."""
    with open(Path(out) / PROGRESS_FILE, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(entry) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def read_progress(out: Path) -> list[dict[str, Any]]:
    """The finished jobs recorded so far (a line torn by a kill is skipped)."""
    from xrm_teleop.reading import read_capped

    path = Path(out) / PROGRESS_FILE
    if not path.exists():
        return []
    text = read_capped(path, "progress", MAX_PLAN_BYTES).decode("utf-8", "replace")
    entries = []
    for line in text.splitlines():
        with contextlib.suppress(ValueError):
            entry = json.loads(line)
            if isinstance(entry, dict):
                entries.append(entry)
    return entries


def job_name(job: Job) -> str:
    return f"{job.subject} ({job.label})" if job.label else job.subject


def _job_key(job: Job) -> tuple[str, str]:
    return job.label, job.subject


def _progress_entry(result: JobResult) -> dict[str, Any]:
    return {
        "label": result.job.label,
        "subject": result.job.subject,
        "folder": result.folder,
        "complete": result.complete,
        "wall_s": result.wall_s,
        "ticks": result.ticks,
        "simulated_s": result.simulated_s,
    }


def jobs_of_plan(plan: dict[str, Any]) -> list[Job]:
    """The plan's jobs (a resumed study streams to no live viewer)."""
    try:
        return [dataclasses.replace(Job(**raw), live_url="") for raw in plan["jobs"]]
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{PLAN_FILE}: not a plan of jobs ({exc})") from None


def run_planned(
    out: Path,
    jobs: list[Job],
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> list[JobResult]:
    """The jobs not yet complete in ``out`` (on a first run: all), each result recorded in
    ``progress.jsonl`` as it comes; a stop raises ``StudyStopped`` with the whole picture."""
    by_key = {_job_key(j): j for j in jobs}
    done: dict[tuple[str, str], JobResult] = {}
    for e in read_progress(out):
        key = (str(e.get("label", "")), str(e.get("subject", "")))
        if e.get("complete") is True and key in by_key:
            done[key] = JobResult(
                by_key[key], str(e["folder"]), True, e["wall_s"], e["ticks"], e["simulated_s"]
            )
    stop_file = StopFile(Path(out).absolute() / STOP_FILE)
    stop_file.clear()  # a resumed run starts unstopped, and says how to resume only if stopped
    (Path(out) / RESUME_FILE).unlink(missing_ok=True)
    todo = [
        dataclasses.replace(j, stop_file=str(stop_file.path))
        for j in jobs
        if _job_key(j) not in done
    ]
    try:
        with make_executor(workers, dask_address) as ex:
            new = run_jobs(
                todo,
                ex,
                progress,
                lambda r: record_progress(out, _progress_entry(r)),
                stop_file.write,
            )
    except StudyStopped as stop:
        stop.finished = [job_name(r.job) for r in done.values()] + stop.finished
        stop.out = Path(out)
        raise
    return sorted([*done.values(), *new], key=lambda r: (r.job.label, r.job.subject))


@dataclass
class JobResult:
    job: Job
    folder: str
    complete: bool
    wall_s: float
    ticks: int
    simulated_s: float  # ticks x the protocol's control period


def run_job(job: Job) -> JobResult:
    """Worker entry point: run one session headless with the fast clock."""
    from xrm_teleop.experiment.rerun_log import LiveTarget
    from xrm_teleop.experiment.session import SessionOptions, run_session

    exit_if_orphaned()
    stop_check = StopFile(job.stop_file) if job.stop_file else None
    if stops.stop_requested() is not None or (stop_check is not None and stop_check()):
        raise JobNotStarted(f"{job.subject} {job.label}".strip() + ": not started")
    t0 = time.perf_counter()
    protocol = from_mapping(Protocol, job.protocol)
    options = SessionOptions(
        subject=job.subject,
        input_spec="sim",
        tactor_spec="none",
        subjects_dir=Path(job.out_dir) / "subjects",
        seed=job.seed,
        clock="fast",
        non_interactive=True,
        task_seconds=job.task_seconds,
        rerun=job.rerun,
        quiet=True,
        profile=Path(job.profile_path),
        live=LiveTarget(job.live_url) if job.live_url else None,
        stop_check=stop_check,
    )
    with stops.busy():  # a stop signal now closes the session incomplete (lifetime.py)
        result = run_session(options, protocol=protocol)
    exit_if_orphaned()  # SIGTERM from a dying parent ended the session: do not go on
    ticks = sum(t.ticks for t in result.trials)
    return JobResult(
        job,
        str(result.folder),
        result.complete,
        time.perf_counter() - t0,
        ticks,
        ticks * protocol.arm.period_s,
    )


def find_profiles(
    names: list[str] | None, subjects_dir: Path = REPO_SUBJECTS
) -> list[tuple[str, Path]]:
    """(name, profile.toml) of each name (a bundled profile's, or a path). Each profile is
    read and checked here, in the parent: a bad one is refused before any output folder
    exists, not in a worker after it."""
    from xrm_teleop.subject import load_profile

    names = list(names or DEFAULT_PROFILES)
    out = []
    for name in names:
        path = Path(name)
        if path.suffix != ".toml":
            path = subjects_dir / name / "profile.toml"
        if not path.exists():
            raise ConfigError(f"simulated subject profile not found: {path}")
        load_profile(path)
        out.append((path.parent.name, path))
    names_seen = [n for n, _ in out]
    if len(set(names_seen)) != len(names_seen):
        raise ConfigError(
            f"--subjects: {', '.join(names_seen)}: each subject once (two profiles named alike "
            "would share one subject folder)"
        )
    return out


def with_generated_profiles(
    profiles: list[tuple[str, Path]], n: int, seed: int, folder: Path
) -> list[tuple[str, Path]]:
    """The first ``n`` profiles; beyond the bundled ones, new subjects drawn within their span
    (``subject.sample_profiles``), written to ``folder`` so the study records who they were."""
    if n <= len(profiles):
        return profiles[:n]
    from xrm_teleop.subject import load_profile

    base = [load_profile(path) for _, path in profiles]
    return profiles + generated_profiles(base, n - len(profiles), seed, folder)


def generated_profiles(
    base: list[SubjectProfile], n: int, seed: int, folder: Path, existing_ok: bool = False
) -> list[tuple[str, Path]]:
    """``n`` new subjects drawn within the span of the loaded ``base`` profiles, each written
    to ``folder/<id>/profile.toml`` (subject ``k`` depends only on ``seed`` and ``k``).
    ``existing_ok`` (a resumed run): a profile already written there is the same one, kept."""
    from xrm_teleop.subject import sample_profiles, write_profile

    drawn = []
    for p in sample_profiles(n, seed, base):
        path = folder / p.id / "profile.toml"
        if not (existing_ok and path.is_file()):
            path = write_profile(p, folder / p.id)
        drawn.append((p.id, path))
    return drawn


# A Dask scheduler answers a connection at once with a handshake of a few hundred bytes.
DASK_TIMEOUT_S = 5.0
_DASK_HANDSHAKE_MAX_BYTES = 1 << 20


def check_dask_address(address: str, timeout_s: float = DASK_TIMEOUT_S) -> None:
    """Fail fast (ConfigError) unless a Dask scheduler answers at ``address``.

    ``distributed`` would wait 30 s for a dead address, and takes the first 8 bytes any other
    server sends as a message length (a web server's reply reads as exabytes). A raw look at
    the scheduler's opening handshake tells them apart first. Only tcp:// is probed this way
    (tls:// handshakes inside TLS: the client's own timeout covers it).
    """
    import socket
    import struct

    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in ("tcp", "tls"):
        raise ConfigError(f"--dask {address}: use tcp://HOST:PORT (or tls://HOST:PORT)")
    host, colon, port_text = rest.rpartition(":")
    host = host.strip("[]")
    if (
        not colon
        or not host
        or not (port_text.isascii() and port_text.isdigit())
        or not 0 < int(port_text) < 65536
    ):
        raise ConfigError(f"--dask {address}: use tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")
    if scheme == "tls":
        return
    hint = "start one with `dask scheduler` on a trusted host, or drop --dask to run locally"
    try:
        sock = socket.create_connection((host, int(port_text)), timeout=timeout_s)
    except OSError as exc:
        raise ConfigError(
            f"--dask {address}: no scheduler there ({exc.strerror or exc}); {hint}"
        ) from None
    except UnicodeError:  # the IDNA codec refuses the host name (an empty label: "a..b")
        raise ConfigError(f"--dask {address}: {host!r} is not a host name") from None
    with sock:
        head = b""
        try:
            while len(head) < 8:
                part = sock.recv(8 - len(head))
                if not part:
                    break
                head += part
        except OSError:  # a timeout: it accepted but never spoke
            pass
    size = struct.unpack("<Q", head)[0] if len(head) == 8 else 0
    if not 0 < size <= _DASK_HANDSHAKE_MAX_BYTES:
        raise ConfigError(
            f"--dask {address}: something listens there but it is not a Dask scheduler "
            f"(no Dask handshake within {timeout_s:g} s); {hint}"
        )


def local_cpus() -> int:
    """This machine's cores (os.cpu_count may not know): the default number of workers."""
    return os.cpu_count() or 1


def start_resource_tracker() -> None:
    """multiprocessing's resource tracker (a helper process of the pool's), started sheltered
    from the stop signals: a terminal that hangs up signals the whole process group, and a
    tracker killed by that SIGHUP would fill the study's last words with its tracebacks."""
    from multiprocessing import resource_tracker

    with stops.sheltered():
        resource_tracker.ensure_running()


@contextlib.contextmanager
def make_executor(workers: int | None, dask_address: str | None):
    """A concurrent.futures executor: local processes, or a Dask cluster's executor."""
    if dask_address:
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError(
                "--dask needs the cluster extra: pip install 'xrm-teleop[cluster]'"
            ) from None
        check_dask_address(dask_address)
        try:
            client = Client(dask_address, timeout=DASK_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"--dask {dask_address}: could not join the scheduler within "
                f"{DASK_TIMEOUT_S:g} s ({exc})"
            ) from None
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
    else:
        if workers is not None and (not isinstance(workers, int) or workers < 1):
            raise ConfigError(f"--workers {workers!r}: must be a whole number >= 1")
        n = workers or local_cpus()
        # spawn, not fork: a forked child inherits the parent's rerun/pybullet threads' locks
        # and can deadlock; spawned workers start clean. The initializer ties each worker's
        # life to this process: a SIGKILLed study leaves no worker running queued jobs.
        start_resource_tracker()
        with cf.ProcessPoolExecutor(
            max_workers=n,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=die_with_parent,
            initargs=(os.getpid(),),
        ) as ex:
            yield ex


def run_jobs(
    jobs: list[Job],
    executor: cf.Executor,
    progress: bool = True,
    on_result: Callable[[JobResult], None] | None = None,
    on_stop: Callable[[int], None] | None = None,
) -> list[JobResult]:
    """Run every job; a rich progress bar counts finished sessions and simulated minutes.
    A stop signal raises ``StudyStopped`` (see the module doc); ``on_stop`` (its signal
    number) comes first: the stop file."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    results: list[JobResult] = []
    futures = {executor.submit(run_job, job): job for job in jobs}
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    errors = []
    try:
        with Progress(*columns, disable=not progress, transient=False) as bar:
            task = bar.add_task("simulated sessions", total=len(jobs))
            for fut in cf.as_completed(futures):
                job = futures[fut]
                try:
                    result = fut.result()
                except Exception as exc:  # one failed subject must not hide the others' results
                    errors.append(f"{job.subject} {job.label}: {exc!r}")
                else:
                    results.append(result)
                    if on_result is not None:
                        on_result(result)
                bar.advance(task)
    except KeyboardInterrupt as stop:
        if on_stop is not None:
            on_stop(stops.stop_signal_of(stop))
        stop_futures(executor, futures)
        seen = {_job_key(r.job) for r in results}
        for fut in futures:
            result = finished_value(fut)
            if result is not None and _job_key(result.job) not in seen:
                results.append(result)
                if on_result is not None:
                    on_result(result)
        ran = {_job_key(r.job) for r in results}
        raise StudyStopped(
            stops.stop_signal_of(stop),
            [job_name(r.job) for r in results if r.complete],
            [job_name(r.job) for r in results if not r.complete],
            [job_name(j) for j in jobs if _job_key(j) not in ran],
        ) from None
    if errors:
        raise DataError("some simulated sessions failed:\n  " + "\n  ".join(errors))
    return sorted(results, key=lambda r: (r.job.label, r.job.subject))


def fresh_out_dir(out: Path | None, stem: str = "study") -> Path:
    """A new output folder, taken for this run alone (``folders.claim_out_dir``). A given
    ``out`` that exists and holds anything, or is a file, or that another run has just taken,
    is refused (ConfigError): a re-run never writes beside, into or over an earlier study.
    Without ``out``: ``out/<stem>-<UTC time>`` (suffixed -2, -3 ... within the same second)."""
    # absolute: Dask workers write the sessions from their own working folder
    if out is not None:
        return claim_out_dir(Path(out).absolute())
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    base = Path("out").absolute() / f"{stem}-{stamp}"
    for n in range(1, 1000):
        candidate = base if n == 1 else base.with_name(f"{stem}-{stamp}-{n}")
        if candidate.exists():
            continue
        try:
            return claim_out_dir(candidate)
        except ConfigError:
            if not candidate.exists():
                raise  # not taken by another run: it cannot be made at all
    raise ConfigError(f"{base}: could not make a new output folder")


def study_jobs(
    protocol: Protocol,
    profiles: list[tuple[str, Path]],
    out: Path,
    seed: int,
    task_seconds: float | None,
    rerun: bool,
    label: str = "",
) -> list[Job]:
    # checked here, in the parent: the workers would each fail on a bad --task-seconds
    data = to_mapping(with_task_seconds(protocol, task_seconds))
    return [
        Job(
            subject=name,
            profile_path=str(path),
            out_dir=str(out),
            seed=seed + i,
            protocol=data,
            task_seconds=task_seconds,
            rerun=rerun,
            label=label,
        )
        for i, (name, path) in enumerate(profiles)
    ]


def run_study(
    protocol: Protocol,
    profiles: list[tuple[str, Path]],
    out: Path,
    *,
    seed: int = 0,
    task_seconds: float | None = None,
    workers: int | None = None,
    dask_address: str | None = None,
    rerun: bool = True,
    progress: bool = True,
    live_subject: str | None = None,
    live_url: str = "",
) -> list[JobResult]:
    """Every subject's session; ``live_subject``'s also streams to the viewer at ``live_url``."""
    jobs = study_jobs(protocol, profiles, out, seed, task_seconds, rerun)
    if live_subject is not None:
        if live_subject not in {job.subject for job in jobs}:
            raise ConfigError(
                f"--live {live_subject}: not one of this study's subjects "
                f"({', '.join(job.subject for job in jobs)})"
            )
        jobs = [
            dataclasses.replace(job, live_url=live_url) if job.subject == live_subject else job
            for job in jobs
        ]
    write_plan(out, {"command": "study", "jobs": [dataclasses.asdict(j) for j in jobs]})
    return run_planned(out, jobs, workers, dask_address, progress)


def resume_study(
    out: Path,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> tuple[dict[str, Any], list[JobResult]]:
    """``study --resume OUT``: the plan, and every job's result (the earlier ones included)."""
    plan = read_plan(out, "study")
    return plan, run_planned(out, jobs_of_plan(plan), workers, dask_address, progress)


# ---- parameter grids ----------------------------------------------------------------------
GRID_AXES = {
    "gamma": ("learner", "gamma"),
    "alpha": ("learner", "alpha"),
    "lambda": ("learner", "lambda_"),
    "scale": ("learner", "prediction_scale"),
    "predictive_threshold": ("task", TASK_PREDICTIVE),
    "reactive_threshold": ("task", TASK_REACTIVE),
    "lag": ("actuator", "delay_s"),  # s of tactor dead time (plus a 100 ms rise when > 0)
    "rule": ("tuning", "rule"),  # the tuned task's update rule (sa, model, none)
    "tuning_start": ("tuning", "start_factor"),  # its start threshold x the predictive one
}


TEXT_AXES = ("scale", "rule")  # the grid axes whose values are words ("sum", "load"; "sa", ...)


def parse_grid(specs: list[str]) -> dict[str, list]:
    """``["gamma=0.9,0.92", "lag=0,0.1"]`` -> {"gamma": [0.9, 0.92], "lag": [0.0, 0.1]}."""
    grid: dict[str, list] = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        if not sep or name not in GRID_AXES:
            raise ConfigError(
                f"--grid {spec!r}: use NAME=V1,V2,... with NAME one of {', '.join(GRID_AXES)}"
            )
        parsed = []
        for v in (item.strip() for item in values.split(",")):
            if not v:
                raise ConfigError(f"--grid {spec!r}: an empty value (use NAME=V1,V2,...)")
            if name in TEXT_AXES:
                parsed.append(v)  # checked as the learner's setting, by apply_point
                continue
            try:
                number = float(v)
            except ValueError:
                raise ConfigError(f"--grid {spec!r}: {v!r} is not a number") from None
            if not math.isfinite(number):
                raise ConfigError(f"--grid {spec!r}: {v} is not allowed: values must be finite")
            parsed.append(number)
        if name in grid:
            raise ConfigError(f"--grid {name}: given twice; list every value once: {name}=V1,V2")
        grid[name] = parsed
    return grid


def grid_points(grid: dict[str, list]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, one dict per point."""
    return [dict(zip(grid, values)) for values in itertools.product(*grid.values())]


def apply_point(protocol: Protocol, point: dict[str, Any]) -> Protocol:
    """A copy of ``protocol`` with one grid point's values set."""
    for name, value in point.items():
        where, attr = GRID_AXES[name]
        if where == "learner":
            protocol = dataclasses.replace(
                protocol, learner=dataclasses.replace(protocol.learner, **{attr: value})
            )
        elif where == "tuning":
            protocol = dataclasses.replace(
                protocol, tuning=dataclasses.replace(protocol.tuning, **{attr: value})
            )
        elif where == "actuator":
            # lag = the ERM's dead time before perceptible vibration, then its 100 ms rise
            dead = (float(value),) * 4
            ramp = (0.1 if value else 0.0,) * 4
            protocol = dataclasses.replace(
                protocol,
                actuator=dataclasses.replace(
                    protocol.actuator, delay_s=dead, rise_s=ramp, fall_s=ramp
                ),
            )
        else:
            protocol = dataclasses.replace(
                protocol,
                tasks=[
                    dataclasses.replace(t, threshold=float(value)) if t.kind == attr else t
                    for t in protocol.tasks
                ],
            )
    protocol.validate()
    return protocol


def label_of(point: dict[str, Any]) -> str:
    return ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in point.items())


def run_grid(
    protocol: Protocol,
    grid: dict[str, list],
    profiles,
    out: Path,
    *,
    seed: int = 0,
    task_seconds: float | None = None,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every grid point x every subject, analysed per point; one row of outcomes per point."""
    jobs = []
    for point in grid_points(grid):
        label = label_of(point)
        jobs += study_jobs(
            apply_point(protocol, point),
            profiles,
            point_dir(out, label),
            seed,
            task_seconds,
            rerun=False,
            label=label,
        )
    plan = {"command": "study", "grid": grid, "jobs": [dataclasses.asdict(j) for j in jobs]}
    write_plan(out, plan)
    run_planned(out, jobs, workers, dask_address, progress)
    return grid_rows(out, grid)


def point_dir(out: Path, label: str) -> Path:
    """A grid point's folder in the grid's ``out``."""
    return Path(out) / label.replace("=", "-").replace(",", "_")


def grid_rows(out: Path, grid: dict[str, list]) -> list[dict[str, Any]]:
    """One row of outcomes per grid point, from the analysis of its sessions."""
    from xrm_teleop.analysis import compute_analysis

    rows = []
    for point in grid_points(grid):
        res = compute_analysis(point_dir(out, label_of(point)))
        row = dict(point)
        row.update(grid_outcome(res))
        rows.append(row)
    return rows


def grid_outcome(result) -> dict[str, Any]:
    """The numbers a grid tabulates for one grid point (from an AnalysisResult)."""
    from xrm_teleop.analysis.stats import KEY_COMPARISON

    stats = result.stats
    out: dict[str, Any] = {}
    for cond in BLIND_TASKS:
        summary = stats.conditions.get(cond)
        if cond == TASK_TUNED and summary is None:
            continue  # a grid without a tuned task keeps its columns
        out[f"{cond}_summed_load"] = summary.mean if summary is not None else float("nan")
    out.update(tuned_outcome(result))
    key = stats.comparison(*KEY_COMPARISON)
    out[f"p_{KEY_COMPARISON[0]}_vs_{KEY_COMPARISON[1]}"] = (
        key.t_p if key is not None else float("nan")
    )
    return out


def tuned_outcome(result) -> dict[str, Any]:
    """A grid point's cue-timing numbers, when it has a tuned task: per task, the mean over
    subjects of |median cue lead - preferred lead|, and the tuned task's convergence."""
    import numpy as np

    tuned = [r for r in result.rows if r.task == TASK_TUNED]
    if not tuned:
        return {}
    out: dict[str, Any] = {}
    for task in (TASK_PREDICTIVE, TASK_TUNED):
        errors = [r.values["lead_error_s"] for r in result.rows if r.task == task]
        out[f"{task}_lead_error_s"] = float(np.nanmean(errors)) if errors else float("nan")
    for key in ("converged_s", "signals_to_converge", "n_feedback_signals"):
        values = np.array([r.values[key] for r in tuned], dtype=float)
        finite = values[np.isfinite(values)]
        out[f"tuned_{key}_median"] = float(np.median(finite)) if finite.size else float("nan")
        out[f"tuned_{key}_n"] = int(np.isfinite(values).sum())
    return out


def write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    """``rows`` as a CSV table, the first row's keys as its header (DataError if none)."""
    import csv

    if not rows:
        raise DataError(f"{path.name}: no studies finished, nothing to write")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path
