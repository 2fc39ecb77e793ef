"""One run of a protocol, from files to a run folder, with the bench made safe on every exit.

``run_protocol`` loads the lab and the protocol (bad input raises ``ConfigError``: located problems),
opens the bench (simulated or real), plans every skill leaf before anything moves (pre-flight), ticks the
tree, and on *every* way out (success, failure, an exception, Ctrl-C, SIGTERM, a lost device) makes the
bench safe and writes the ``safe_state`` event as the journal's last line, then ``summary.json``.

``resume_run`` continues a killed run from its folder: the journal says what finished, the tree is
replayed to where it stood (``bt_lab.tree.replay``), devices are put back as the journal left them
(relays, dispenser fills), and an action that started but never finished stops the resume (exit 3)
unless the operator says how to treat it (``--interrupted done|redo``).

Ctrl-C once asks for a pause at the next safe point: no new action starts, running ones (a dispense)
finish; then the run waits for Enter (or SIGUSR1 when there is no terminal). Ctrl-C twice aborts.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TypedDict, cast

from py_trees.common import Status

from bt_lab.clock import ScaledClock, SimulatedClock, WallClock
from bt_lab.config.lab import default_lab_path, load_lab
from bt_lab.config.located import ConfigError, Problem
from bt_lab.config.units import QuantityError, parse_quantity
from bt_lab.learning import SkillLibrary
from bt_lab.robot import Panda
from bt_lab.tree import ledger
from bt_lab.tree.builder import build_tree
from bt_lab.tree.context import RunContext
from bt_lab.tree.loader import load_protocol
from bt_lab.tree.replay import Replay, instrument

from . import events as ev
from .console import Console, StepGate, hms, tick_status
from .events import ABSENT
from .fingerprint import changed_parts, fingerprint, translate_events, tree_diff
from .geometry import geometry_fields, protocol_guard, resume_guard
from .journal import JournalRecorder, read_journal, read_journal_checked, write_clean_journal
from .lock import RunFolderLock
from .preflight import preflight
from .runner import Runner, RunOutcome
from .volumes import refuse_bad_volumes

#: a dose missing less than this (mL) is complete: ``--interrupted rest`` then records it as done
REST_MIN_ML = 0.01

__all__ = ["RunOptions", "run_protocol", "resume_run", "make_clock", "open_bench", "prepare", "parse_fault",
           "Interrupted", "PreflightFailed"]

from bt_lab.sim import persistence  # noqa: E402
from bt_lab.sim.lab import FAULTS, WINDOWED_FAULTS, SimBench  # noqa: E402  (the faults a simulated bench can inject)


@dataclass
class RunOptions:
    protocol: str
    lab: str | None = None
    out: str | None = None
    speed: float | None = None
    realtime: bool = False
    step: bool = False
    skills: str | None = None
    quiet: bool = False
    json: bool = False  # the event stream as JSON lines on stdout (bt_lab.run.console), nothing else
    seed: int = 0
    faults: list[tuple] = field(default_factory=list)  # (name, time_s) or (name, time_s, duration_s)
    preflight: bool = True
    viz: bool = False


class PreflightFailed(Exception):
    """A motion cannot be planned: the run refuses to start. ``problems`` locate the leaves."""

    def __init__(self, problems: list[Problem], folder: Path):
        super().__init__("\n".join(str(p) for p in problems))
        self.problems = problems
        self.folder = folder


class Interrupted(Exception):
    """A resumed run found actions that started and never finished (exit status 3)."""

    def __init__(self, actions: list[dict], events: list[dict] | None = None):
        self.actions = actions
        lines = []
        for a in actions:
            line = (f"{a.get('kind')} {a['action_id']} ({_what(a)}) started at t={a.get('time', 0):.1f} s "
                    "and did not finish")
            if a.get("kind") == "dispense" and events is not None:
                delivered, estimated = _cut_volume(events, a)
                asked = ledger.requested_for(events, a["action_id"]) or float(a.get("volume_ml") or 0.0)
                bounds = ledger.cut_bounds(events, a["action_id"])
                sent = bounds[1] - bounds[0] if bounds is not None else 0.0  # sent, never confirmed
                unsure = f" (up to {delivered + sent:.1f}: the last opening was sent and " \
                         "never confirmed)" if sent > 0.05 else ""
                done = (f"'done' records {delivered + sent:.1f} mL (you say it ran: the unconfirmed opening "
                        "counts)" if sent > 0.05 else f"'done' records {delivered:.1f} mL")
                line += (f": {'about ' if estimated else ''}{delivered:.1f} of {asked:g} mL delivered{unsure}"
                         f"{' (estimated: the valve was not confirmed closed)' if estimated and not unsure else ''}; "
                         f"{done}, 'rest' delivers the missing "
                         f"{max(asked - delivered, 0.0):.1f} mL, 'redo' delivers {asked:g} mL again "
                         f"({delivered + asked:.1f} mL in all)")
            lines.append(line)
        super().__init__("\n".join(lines))


def _cut_volume(events: list[dict], started: dict) -> tuple[float, bool]:
    """What an interrupted dose delivered so far (all its attempts), and whether that is an estimate."""
    aid = started["action_id"]
    delivered = ledger.delivered_for(events, aid)
    estimated = any(isinstance(e, ev.DispenseCancelled) and e.action_id == aid and e.estimated
                    for e in _typed(events))
    bounds = ledger.cut_bounds(events, aid)
    if bounds is not None:  # killed with an opening sent: rebuilt from the journaled valve events
        delivered += bounds[0]
        estimated = True
    return delivered, estimated


def _what(event: dict) -> str:
    if event.get("kind") == "dispense":
        return f"{event.get('volume_ml')} mL {event.get('reagent')}"
    if event.get("kind") == "motion":
        return f"{event.get('skill')} at {event.get('object')}"
    if event.get("kind") == "relay":
        return f"relay {event.get('relay')} {'on' if event.get('on') else 'off'}"
    return event.get("name") or event.get("path", "")


def parse_fault(text: str) -> tuple:
    """``NAME@TIME`` (``ph-dropout@20min``) -> (name, seconds); ``NAME@TIME+DURATION``
    (``camera-fail@10min+2min``, a fault of ``WINDOWED_FAULTS`` that ends) -> (name, seconds, duration);
    ValueError with a clear message."""
    name, sep, when = text.partition("@")
    if not sep or name not in FAULTS:
        raise ValueError(f"--fault {text!r}: expected NAME@TIME with NAME one of {', '.join(FAULTS)}, "
                         "e.g. ph-dropout@20min")
    when, plus, lasting = when.partition("+")
    if plus and name not in WINDOWED_FAULTS:
        raise ValueError(f"--fault {text!r}: only {' and '.join(WINDOWED_FAULTS)} take a duration "
                         "(NAME@TIME+DURATION)")
    try:
        seconds = parse_quantity(when.strip(), "duration")
        duration = parse_quantity(lasting.strip(), "duration") if plus else None
    except QuantityError as exc:
        raise ValueError(f"--fault {text!r}: {exc}") from None
    if seconds < 0:
        raise ValueError(f"--fault {text!r}: the time is on the run's clock, which starts at 0")
    if duration is None:
        return name, seconds
    if not duration > 0:
        raise ValueError(f"--fault {text!r}: the duration after '+' must be more than 0")
    return name, seconds, duration


def make_clock(speed: float | None, realtime: bool, start: float = 0.0):
    if realtime:
        return WallClock(start=start)
    if speed is not None:
        return ScaledClock(speed, start=start, held=True)  # released when the tree starts ticking
    return SimulatedClock(start=start)


def open_bench(lab, clock, seed: int = 0):
    """The bench for ``lab``: simulated for a ``sim`` lab, the real drivers otherwise."""
    if lab.backend == "sim":
        from bt_lab.sim.lab import simulated_bench

        return simulated_bench(lab, clock, seed=seed)
    from .bench import real_bench

    return real_bench(lab, clock)


def prepare(options: RunOptions):
    """Load and check everything a run needs, before any device is opened. Raises ConfigError."""
    lab = load_lab(options.lab or default_lab_path())
    skills = SkillLibrary(options.skills)
    protocol = load_protocol(options.protocol, lab=lab, skills=skills.names())
    return lab, skills, protocol


def _typed(events) -> list[ev.Event]:
    """Journal lines (dicts) or events as events (``events.parse``); a line of the wrong shape is skipped."""
    out = []
    for e in events:
        try:
            out.append(ev.parse(e))
        except ev.EventError:
            continue
    return out


def _cut_doses(events: list[dict]) -> str:
    """What the doses an abort cut delivered (this session's ``dispense_cancelled``), for the reason."""
    cuts = [f"; {e.action_id} cut: {float(e.volume_ml or 0):.1f} of {e.requested_ml:g} "
            f"mL {e.get('reagent')} delivered" for e in _typed(events) if isinstance(e, ev.DispenseCancelled)
            and isinstance(e.requested_ml, (int, float)) and not isinstance(e.requested_ml, bool)]
    return "".join(cuts)


def safe_folder_name(name: str, most: int = 80) -> str:
    """A protocol's name as one safe path component: letters, digits, ``._-`` (no ``/``, no ``..``)."""
    import re

    text = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._-")[:most]
    return text or "protocol"


def _run_folder(options: RunOptions, protocol_name: str) -> Path:
    if options.out:
        folder = Path(options.out)
        too_long = [part for part in folder.parts if len(part.encode()) > 255]
        if too_long:
            raise ConfigError([Problem(str(folder)[:80] + "...", 1, 1,
                                       f"--out: a folder name of {len(too_long[0].encode())} bytes is longer "
                                       "than the file system allows (255)")])
        return folder
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{safe_folder_name(protocol_name)}"


class _PromptInterrupted(Exception):
    """Ctrl-C during --step's read of a key press (raised by the SIGINT handler, caught by read_step)."""


class _Signals:
    """SIGINT: first a pause at the next safe point, then an abort. SIGTERM: abort. SIGUSR1: continue
    a paused run (Enter does it on a terminal). Handlers only set flags; the runner acts on them."""

    def __init__(self):
        self.pause = False
        self.abort: str | None = None
        self.resume = False
        self.prompting = False  # in --step's read of a key press (read_step)
        self._old = {}

    def __enter__(self):
        if self._old:  # already installed (before the journal was opened)
            return self
        handlers = {signal.SIGINT: self._int, signal.SIGTERM: self._term, signal.SIGUSR1: self._usr1}
        for sig, handler in handlers.items():
            try:
                self._old[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread (a test driving run_protocol): no signals then
                pass
        return self

    def _int(self, signum, frame):
        if self.prompting:  # held at a safe point already: Ctrl-C at the prompt stops the run, as q does
            self.abort = "SIGINT at a step"
            raise _PromptInterrupted  # out of the blocking read (Python retries a read a signal interrupts)
        if self.pause or self.abort:
            self.abort = "SIGINT (twice)"
        else:
            self.pause = True

    def read_step(self, read_line=None) -> str:
        """``--step``'s key press (a line of stdin); "" (stop) when Ctrl-C comes while it waits."""
        if read_line is None:
            if sys.stdin is None:  # no input at all (<&-): the end of the input, which stops the run
                return ""
            read_line = sys.stdin.readline
        try:
            self.prompting = True
            if self.abort:
                return ""
            return read_line()
        except _PromptInterrupted:
            return ""
        finally:
            self.prompting = False

    def _term(self, signum, frame):
        self.abort = "SIGTERM"

    def _usr1(self, signum, frame):
        self.resume = True

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        return False


class _FaultSchedule:
    """Faults to inject at run-clock times; a deadline for the runner so the clock stops there."""

    def __init__(self, faults, bench, recorder):
        self.pending = sorted(faults, key=lambda f: f[1])
        self.bench = bench
        self.recorder = recorder

    def due(self, now: float) -> None:
        while self.pending and self.pending[0][1] <= now:
            name, at, *window = self.pending.pop(0)
            inject = self.bench.faults.get(name) if isinstance(self.bench, SimBench) else None
            if inject is None:
                self.recorder.emit(ev.FaultUnavailable(fault=name, reason="this bench cannot inject it"))
                continue
            inject(*window)  # a windowed fault (camera-fail@T+D) takes its duration
            self.recorder.emit(ev.FaultInjected(fault=name, at=at))

    def next_deadline(self) -> float | None:
        return self.pending[0][1] if self.pending else None

    def not_reached(self, now: float) -> None:
        """The run ended with faults still to come: each is said (``fault_unavailable``), never silently
        dropped (a success would read as a fault ridden out)."""
        for name, at, *_ in self.pending:
            self.recorder.emit(ev.FaultUnavailable(
                fault=name, reason=f"not reached: the run ended at {hms(now)}, before {hms(at)}"))
        self.pending = []


def _check_preflight(protocol, lab, skills, panda, bench, recorder, ctx) -> list[Problem]:
    q_start = panda.q_ready if lab.robot.backend != "sim" else bench.robot.q()  # a real arm goes there next
    checks = preflight(protocol, lab, skills, panda, q_start)
    problems = []
    for c in checks:
        recorder.emit(ev.Preflight(path=c.path, leaf=c.name, skill=c.skill, object=c.object, ok=c.ok,
                                   rmrc_steps=c.plan.iterations, deviation_m=c.plan.max_deviation_m,
                                   failure=c.failure,
                                   message="" if c.ok else (c.plan.message if not c.planned else c.problem),
                                   **geometry_fields(c)))
        if c.ok:
            ctx.plans[c.path] = c.plan
        else:
            path, line, col = c.where.rsplit(":", 2)
            problems.append(Problem(path, int(line), int(col), f"{c.name}: {c.problem}"))
    ctx.geometry_guard = protocol_guard(protocol, lab, panda, checks)
    return problems


class ContextTiming(TypedDict):
    """``RunContext``'s policy fields, as the lab file's ``timing:`` sets them."""

    probe_poll_s: float
    probe_timeout_s: float
    reading_fresh_s: float


def context_timing(lab) -> ContextTiming:
    """The run context's policy constants from the lab file's ``timing:`` (``config.lab.Timing``)."""
    t = lab.timing
    return {"probe_poll_s": t.probe_poll_s, "probe_timeout_s": t.probe_timeout_s,
            "reading_fresh_s": t.reading_fresh_s}


def run_protocol(options: RunOptions, out=None, err=None, replay: Replay | None = None,
                 folder: Path | None = None, lock: RunFolderLock | None = None) -> tuple[RunOutcome, Path]:
    """Run a protocol; returns the outcome and the run folder. Raises ConfigError for bad input (and for
    a run folder another process holds: ``run.lock``) and PreflightFailed when a motion cannot be planned
    (the folder then holds the journal of it). ``lock``: the folder's lock, already held (a resume)."""
    out = out or sys.stdout
    err = err or sys.stderr
    lab, skills, protocol = prepare(options)
    start = replay.last_time if replay is not None else 0.0
    volumes = refuse_bad_volumes(protocol, lab) if options.preflight and replay is None else None
    clock = make_clock(options.speed, options.realtime, start=start)
    fresh = folder is None
    if folder is None:
        folder = _run_folder(options, protocol.name)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError([Problem(str(folder)[:200], 1, 1,
                                   f"cannot make the run folder: {exc.strerror or exc}")]) from None
    if lock is None:
        lock = RunFolderLock(folder).acquire()  # before anything is written into the folder
    try:
        if fresh and (folder / "journal.jsonl").exists():
            raise ConfigError([Problem(str(folder / "journal.jsonl"), 1, 1,
                                       "this folder already holds a run: continue it with 'bt-lab resume "
                                       f"{folder}', or give --out another folder")])
        return _run_in(folder, options, lab, skills, protocol, clock, out, err, replay, volumes)
    finally:
        lock.release()


def _run_in(folder, options, lab, skills, protocol, clock, out, err, replay, volumes=None):
    # the handlers go in before the journal is opened: a signal at any moment after it still ends with
    # safe_state (it only sets a flag, which the runner reads as soon as it starts)
    signals = _Signals().__enter__()
    console = Console("json" if options.json else "quiet" if options.quiet else "human", out=out, err=err)
    try:
        recorder = JournalRecorder(folder, clock, resume=replay is not None)
    except BaseException:
        signals.__exit__(None, None, None)
        raise
    if replay is not None:
        ours = {id(line) for line in replay.session_lines}
        console.prime([e for e in replay.events if id(e) not in ours])  # the tree, the totals, the rounds so far
        for line in replay.session_lines:  # what this resume wrote before the run: shown as this session's
            console(line)
    recorder.subscribe(console)  # the console is a subscriber of the journal's event stream
    if replay is None:
        from .report import tree_snapshot

        snapshot = tree_snapshot(protocol.root)
        recorder.emit(ev.RunStarted(protocol=str(Path(options.protocol).resolve()), lab=lab.path,
                                    backend=lab.backend, clock=type(clock).__name__, speed=options.speed,
                                    realtime=options.realtime, seed=options.seed, skills=str(skills.path),
                                    fingerprint=fingerprint(protocol, lab, snapshot)))
        recorder.emit(ev.Tree(**snapshot))
        if volumes is not None:  # the chemistry pre-flight (run.volumes): its fills, levels and warnings
            recorder.emit(ev.PreflightVolumes(fills_ml=volumes.fills, reservoirs_low_ml=volumes.reservoirs,
                                              warnings=[str(w) for w in volumes.warnings]))
            for w in volumes.warnings:
                print(f"warning: {w}", file=err)
    else:
        changes = replay.accepted_changes
        if changes:  # --accept-changes: the new tree and its fingerprint start a new era of node ids
            from .report import tree_snapshot

            snapshot = tree_snapshot(protocol.root)
            # (the tree event is written)
            recorder.emit(ev.RunResumed(from_time=replay.last_time, accepted_changes=changes,
                                        fingerprint=fingerprint(protocol, lab, snapshot)))
        else:
            recorder.emit(ev.RunResumed(from_time=replay.last_time))
    bench = None
    outcome = RunOutcome("aborted", "did not start", 0, clock.now(), clock.now())
    viz = None
    wall_start = time.monotonic()
    # summary.json follows the event stream: written with the journal's last line (safe_state)
    recorder.subscribe(_SummaryFile(folder, protocol, wall_start, lambda: outcome))
    refused: list[Problem] = []
    with signals:
        try:
            if signals.abort:
                raise KeyboardInterrupt  # stopped before anything was opened
            bench = open_bench(lab, clock, seed=options.seed)
            from .devices_check import record_device_settings  # camera's locked settings, probes' devices
            record_device_settings(bench, recorder)
            if isinstance(bench, SimBench):  # the simulated world outlives a kill
                saved_world = folder / "sim_state.json"
                if replay is not None and saved_world.exists():
                    persistence.restore_from_file(bench.world, saved_world)
                    recorder.emit(ev.Restored(world=saved_world.name))
                persistence.persist_to(bench.world, saved_world)
            panda = Panda(tcp=lab.robot.tcp)
            ctx = RunContext(bench=bench, skills=skills, panda=panda, recorder=recorder,
                             start_time=float(replay.run_started.get("time", 0.0)) if replay else clock.now(),
                             replay=replay, **context_timing(lab))
            thermometers = [name for name, p in lab.probes.items() if p.kind == "temperature"]
            if thermometers:
                recorder.temperature_probe = lambda: ctx.readings.get(thermometers[0], (None, None))[1]
            if replay is not None:
                _restore(replay, ctx, bench, recorder)
            root = build_tree(protocol.root, ctx)
            node_journal = instrument(root, ctx)  # the visitor writing each node's node_finished
            if options.preflight and replay is None:
                refused = _check_preflight(protocol, lab, skills, panda, bench, recorder, ctx)
                if refused:
                    outcome = RunOutcome("failed", "pre-flight: " + "; ".join(p.message for p in refused), 0,
                                         clock.now(), clock.now())
                    raise PreflightFailed(refused, folder)
            elif replay is not None:  # every leaf still to run re-plans: check each against today's bench
                ctx.geometry_guard = resume_guard(protocol, lab, skills, panda, bench.robot.q())
            if lab.robot.backend != "sim" and replay is None:  # a real arm stands wherever it was left
                from .start_pose import bring_to_start, start_move_guard  # after pre-flight: a refusal moves nothing

                q_was = [round(float(x), 6) for x in bench.robot.q()]
                if bring_to_start(bench.robot, panda.q_ready, guard=start_move_guard(lab, panda)):
                    recorder.emit(ev.MovedToStart(q_from=q_was, q_to=[round(float(x), 6) for x in panda.q_ready]))
            if options.viz:
                viz = _live_view(lab, err)
                if viz is not None and hasattr(bench.robot, "on_gripper"):
                    bench.robot.on_gripper(viz.gripper)
            schedule = _FaultSchedule(options.faults, bench, recorder)

            def on_tick(runner):
                console.status(tick_status(runner.scan(), clock.now()))  # the runner's walk of this tick
                if viz is not None:
                    viz.show(bench.robot.q(), clock.now(), bench.robot.gripper_width())

            runner = Runner(root, clock, progress=on_tick, stop_requested=lambda: signals.abort is not None,
                            extra_deadline=schedule.next_deadline, before_tick=schedule.due, flush=recorder.flush,
                            visitors=[node_journal],
                            wall_nap=0.04 if viz is not None else 0.2)  # a live view wants smooth updates
            runner.pause_control = _PauseControl(signals, ctx, root, recorder, console.say)
            gate = None
            if options.step:  # --step: one key press per world-changing action (bt_lab.run.console)
                gate = StepGate(ctx, root, read_line=signals.read_step, say=console.say)
                recorder.subscribe(gate.on_event)
                pause = runner.pause_control

                def step_control(r):
                    pause(r)  # a Ctrl-C pause first; the gate then holds the next action again
                    gate(r)

                runner.pause_control = step_control
                runner.stop_requested = lambda: signals.abort is not None or gate.stop
            if hasattr(clock, "release"):
                clock.release()
            outcome = runner.run()
            schedule.not_reached(clock.now())
            if gate is not None and gate.stop and not signals.abort:
                outcome = RunOutcome("aborted", "stopped at a step", runner.ticks, outcome.started, clock.now())
            if signals.abort:
                outcome = RunOutcome("aborted", f"stopped by {signals.abort}" + _cut_doses(recorder.events),
                                     runner.ticks, outcome.started, clock.now())
        except PreflightFailed:
            raise
        except KeyboardInterrupt:
            outcome = RunOutcome("aborted", "interrupted", 0, outcome.started, clock.now())
        except Exception as exc:  # an exception must still leave the bench safe, with the reason recorded
            outcome = RunOutcome("failed", f"{type(exc).__name__}: {exc}", 0, outcome.started, clock.now())
            recorder.emit(ev.Error(reason=outcome.reason))
        finally:
            console.close()
            if viz is not None:
                viz.close()
            made_safe = bench.make_safe() if bench is not None else ["no device was opened"]
            try:  # a subscriber that raises here (it fails the emit) must not keep safe_state out
                recorder.emit(ev.RunFinished(status=outcome.status, reason=outcome.reason))
            finally:
                try:
                    recorder.emit(ev.SafeState(made_safe=made_safe))
                finally:
                    if bench is not None:
                        bench.close(make_safe=False)  # made safe just above
                    recorder.close()
    return outcome, folder


def _live_view(lab, err):
    try:
        from .view import LiveView
    except ImportError as exc:
        print(f"--viz: the 3D view is not available: {exc}", file=err)
        return None
    try:
        viz = LiveView(lab)
        url = viz.start()  # None: it could not start and has said why; the run goes on
    except Exception as exc:  # the run goes on without the view
        print(f"--viz: cannot start the 3D view ({type(exc).__name__}: {exc}); running without it", file=err)
        return None
    if url is None:
        return None
    print(f"3D view: {url}", file=err, flush=True)
    return viz


class _SummaryFile:
    """``summary.json``, a subscriber of the run's event stream: the status, reason and run clock of the
    session's ``run_finished``, written (with the report) when the journal's last line, ``safe_state``, is.
    ``session()`` gives what the stream does not carry: the runner's ticks and the session's start."""

    def __init__(self, folder: Path, protocol, wall_start: float, session):
        self.folder, self.protocol, self.wall_start, self.session = folder, protocol, wall_start, session
        self.finished: ev.RunFinished | None = None

    def __call__(self, e: ev.Event) -> None:
        if isinstance(e, ev.RunFinished):
            self.finished = e
        elif isinstance(e, ev.SafeState):
            outcome = self.session()
            if self.finished is not None:
                f = self.finished
                outcome = RunOutcome(f.status or outcome.status, f.reason if f.reason is not ABSENT else outcome.reason,
                                     outcome.ticks, outcome.started,
                                     float(f.time) if f.time is not None else outcome.ended)
            _write_summary(self.folder, self.protocol, outcome, self.wall_start)


def _write_summary(folder: Path, protocol, outcome: RunOutcome, wall_start: float) -> None:
    results = {}
    try:
        from .report import summarise_results

        results = summarise_results(folder)
    except ImportError:
        pass
    except Exception as exc:  # the summary must be written whatever the report code thinks of the data
        results = {"error": f"{type(exc).__name__}: {exc}"}
    previous = {}
    path = folder / "summary.json"
    if path.exists():
        try:
            previous = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            previous = {}
    wall = round(time.monotonic() - wall_start, 3)
    summary = {
        "status": outcome.status,
        "reason": outcome.reason,
        "protocol": protocol.name,
        "durations": {"run_clock_s": round(outcome.ended, 3),
                      "this_session_clock_s": round(outcome.ended - outcome.started, 3),
                      "wall_s": round(wall + previous.get("durations", {}).get("wall_s", 0.0), 3)},
        "ticks": outcome.ticks,
        "sessions": sum(isinstance(e, (ev.RunStarted, ev.RunResumed)) for e in _typed(read_journal(folder))),
        "results": results,
    }
    path.write_text(json.dumps(_finite(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    try:
        from .report import write_report

        write_report(folder)
    except ImportError:
        pass
    except Exception as exc:
        (folder / "report_error.txt").write_text(f"{type(exc).__name__}: {exc}\n", encoding="utf-8")


def _finite(value):
    """``value`` with every non-finite float as None: summary.json is strict JSON (no NaN, no Infinity)."""
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


class _PauseControl:
    """Turns a pause request into a pause at the next safe point, and waits there."""

    def __init__(self, signals, ctx, root, recorder, say):
        self.signals, self.ctx, self.root, self.recorder, self.say = signals, ctx, root, recorder, say

    def __call__(self, runner) -> None:
        if not self.signals.pause:
            return
        self.ctx.pausing = True
        busy = [leaf for leaf in self.root.iterate()
                if leaf.status == Status.RUNNING and getattr(leaf, "_action_open", False)]
        if busy:
            return  # let the running action finish first
        self.recorder.emit(ev.Paused(reason="Ctrl-C"))
        tty = sys.stdin is not None and sys.stdin.isatty()
        self.say("paused at a safe point: " + ("press Enter to go on" if tty else "send SIGUSR1 to go on")
                 + ", Ctrl-C again to abort")
        while self.signals.abort is None and not self.signals.resume:
            if tty:
                import select

                ready, _, _ = select.select([sys.stdin], [], [], 0.2)
                if ready:
                    sys.stdin.readline()
                    break
            else:
                time.sleep(0.2)
        self.signals.pause = self.signals.resume = False
        self.ctx.pausing = False
        if self.signals.abort is None:
            self.recorder.emit(ev.Unpaused())


def _restore(replay: Replay, ctx: RunContext, bench, recorder: JournalRecorder) -> None:
    """Put the context and the devices back as the journal left them."""
    from .devices_check import restore_camera_reference

    restore_camera_reference(bench, replay.events)  # drift from the run's first image, not this session's
    typed = _typed(replay.events)
    # not the in-memory stand-ins (an action marked done, as if it had finished: not a journal line)
    journal = [e for e in typed if not (isinstance(e, ev.ActionFinished) and e.marked_done)]
    totals, _ = ledger.dispensed(journal)
    ctx.dispensed_ml.update(totals)  # the one function every total comes from (tree.ledger)

    def used(e) -> None:  # what a dose took from its reservoir, when its fill was not journaled
        dispenser = bench.dispensers.get(e.reagent or None)
        if dispenser is None:
            return
        if e.get("fill_left_ml") is not None:
            dispenser.fill_ml = float(e.fill_left_ml)
        else:
            dispenser.fill_ml = max(0.0, dispenser.fill_ml - float(e.get("volume_ml", 0.0)))

    cut_ids = {e.action_id for e in journal if isinstance(e, ev.DispenseCancelled)}
    for e in journal:
        if isinstance(e, ev.ActionFinished) and e.ok is not False:
            if e.kind == "dispense":
                used(e)
            elif e.kind == "image" and e.vial is not None and e.vial is not ABSENT and e.L is not ABSENT:
                when = e.time_s if e.time_s is not ABSENT else e.time
                assert when is not None, "an event read from the journal has its time"
                ctx.colours.setdefault(e.vial, []).append((when, (e.L, e.a, e.b)))
            ctx.last_change = max(ctx.last_change, float(e.time or 0.0))
        elif isinstance(e, ev.InterruptedMarkedDone):
            if e.kind == "dispense" and e.delivered_ml is ABSENT:
                dispenser = bench.dispensers.get(e.reagent or None)  # an older journal: the dose as asked
                if dispenser is not None and e.action_id not in cut_ids:
                    dispenser.fill_ml = max(0.0, dispenser.fill_ml - float(e.get("volume_ml", 0.0)))
            else:
                ctx.last_change = max(ctx.last_change, float(e.time or 0.0))
        elif isinstance(e, ev.DispenseCancelled):
            used(e)  # what a cut dose delivered left the reservoir too
            ctx.last_change = max(ctx.last_change, float(e.time or 0.0))
        elif isinstance(e, ev.Measurement) and e.probe:
            when = e.time_s if e.time_s is not ABSENT else e.time
            ctx.readings[e.probe] = (float(when or 0.0), float(e.value))
    # Relays as the protocol last set them (the firmware's watchdog switched everything off when the
    # host died): a heater that was on is switched on again, and the journal says so.
    relays = {}
    for e in typed:
        if isinstance(e, (ev.ActionFinished, ev.InterruptedMarkedDone)) and e.kind == "relay" \
                and e.ok is not False and e.relay:
            relays[e.relay] = bool(e.on)
    for name, on in relays.items():
        if on and name in bench.relays:
            bench.relays[name].set(True)
            recorder.emit(ev.Restored(relay=name, on=True))


def _check_fingerprint(folder: Path, events: list[dict], started: dict, accept: bool) -> dict | None:
    """Compare the tree, its files and the lab with the fingerprint of the run's last session. A change
    raises ConfigError (a short diff, located at the new nodes) unless ``accept``; then returns the new
    tree's nodes and the changes. None when nothing changed (or an older journal has no fingerprint)."""
    recorded = started.get("fingerprint")
    typed = _typed(events)
    for e in typed:
        if isinstance(e, ev.RunResumed) and isinstance(e.fingerprint, dict):
            recorded = e.fingerprint
    if not isinstance(recorded, dict):
        return None
    options = RunOptions(protocol=started["protocol"], lab=started.get("lab"), skills=started.get("skills"))
    lab, _skills, protocol = prepare(options)
    from .report import tree_snapshot

    snapshot = tree_snapshot(protocol.root)
    now = fingerprint(protocol, lab, snapshot)
    parts = changed_parts(recorded, now)
    if not parts:
        return None
    old_nodes = next((e.nodes for e in reversed(typed) if isinstance(e, ev.Tree) and isinstance(e.nodes, list)),
                     [])
    diff = tree_diff(old_nodes, snapshot["nodes"])
    if accept:
        # the changed tree passes the chemistry pre-flight a fresh run of it would (whole: conservative)
        refuse_bad_volumes(protocol, lab)
        return {"nodes": snapshot["nodes"], "changes": parts + [text for _, text in diff]}
    where = {n.path: n for n in protocol.root.walk()}
    problems = [Problem(str(folder / "journal.jsonl"), 1, 1,
                        "the run's files changed since it started (" + "; ".join(parts) + "): resume refuses "
                        "to go on with another protocol; undo the change, or pass --accept-changes to match "
                        "the nodes by their identity (path and parameters)")]
    for node, text in diff:
        spec = where.get(node["path"]) if node is not None else None
        if spec is not None:
            problems.append(Problem(spec.source.path, spec.source.line, spec.source.col, text))
        else:
            problems.append(Problem(started["protocol"], 1, 1, text))
    raise ConfigError(problems)


def _accepted_volume(nodes: list[dict], action_id: str, asked: float) -> float:
    """The volume (mL) the changed tree's dispense node of ``action_id`` asks; ``asked`` if none."""
    path = str(action_id).partition("#")[0]
    node = next((n for n in nodes if n.get("path") == path and n.get("type") == "dispense"), None)
    try:
        return float(node["params"]["volume"]) if node is not None else asked
    except (KeyError, TypeError, ValueError):
        return asked


def resume_run(folder, interrupted: str | None = None, out=None, err=None, speed=None, quiet=False,
               faults=(), accept_changes: bool = False, as_json: bool = False) -> tuple[RunOutcome, Path]:
    """Continue the run in ``folder``. Raises Interrupted (exit 3) when an action started and did not
    finish and ``interrupted`` is None; ``done`` counts it as done, ``redo`` does it again. A run that
    ended (success or failure) is not resumed; an aborted one is."""
    folder = Path(folder)
    if not (folder / "journal.jsonl").is_file():
        raise ConfigError([Problem(str(folder / "journal.jsonl"), 1, 1, "no journal: not a run folder")])
    lock = RunFolderLock(folder).acquire()  # before the journal is read: one process per run folder
    try:
        return _resume_locked(folder, lock, interrupted, out, err, speed, quiet, faults, accept_changes, as_json)
    finally:
        lock.release()


def _resume_locked(folder, lock, interrupted, out, err, speed, quiet, faults, accept_changes=False, as_json=False):
    events, problems = read_journal_checked(folder)
    if problems:  # a bad line inside the journal is not skipped (the journal is rewritten from what is read)
        raise ConfigError(problems)
    if not events:
        raise ConfigError([Problem(str(folder / "journal.jsonl"), 1, 1, "no journal: not a run folder")])
    replay = Replay.from_events(events)
    if not replay.run_started:
        raise ConfigError([Problem(str(folder / "journal.jsonl"), 1, 1, "the journal has no run_started event")])
    raw = events
    accepted = _check_fingerprint(folder, events, replay.run_started, accept_changes)
    head: list[dict] = []
    if accepted:
        events = translate_events(events, accepted["nodes"])  # matched by stable identity, not position
        replay = Replay.from_events(events)
        replay.accepted_changes = accepted["changes"]
        # the new tree opens a new era of node ids in the journal, before any decision about them
        head = [ev.Tree(time=replay.last_time, nodes=accepted["nodes"]).to_json()]
    typed = [ev.parse(e) for e in events]  # read_journal gives only lines parse takes
    ended = [i for i, e in enumerate(typed) if isinstance(e, ev.RunFinished)]
    last_start = max(i for i, e in enumerate(typed) if isinstance(e, (ev.RunStarted, ev.RunResumed)))
    last_end = typed[ended[-1]] if ended else None
    if isinstance(last_end, ev.RunFinished) and ended[-1] > last_start and last_end.status in ("success", "failed"):
        raise ConfigError([Problem(str(folder / "journal.jsonl"), 1, 1,
                                   f"this run ended ({last_end.status}"
                                   f"{': ' + last_end.reason if last_end.reason else ''}); "
                                   "there is nothing to resume: start a new run")])
    if (folder / "sim_state.json").exists():  # the simulated world the run left, before anything is written
        persistence.check_file(folder / "sim_state.json")
    pending = replay.interrupted
    if pending and interrupted is None:
        raise Interrupted(pending, events)
    started = replay.run_started
    options = RunOptions(protocol=started["protocol"], lab=started.get("lab"), out=str(folder),
                         speed=speed,  # not the killed run's: a simulated resume jumps unless --speed again
                         realtime=bool(started.get("realtime")), skills=started.get("skills"), quiet=quiet,
                         json=as_json,
                         seed=int(started.get("seed", 0)), faults=list(faults), preflight=False)
    if pending:
        decisions = []
        t = replay.last_time
        for a in pending:
            aid = a["action_id"]
            sent = 0.0  # an opening sent and never confirmed when the run died (it may or may not have run)
            if a.get("kind") == "dispense":
                bounds = ledger.cut_bounds(events, aid)
                if bounds is not None:  # killed mid-dose: the journal gets what its valve events say it delivered
                    least, most = bounds  # an opening sent and never confirmed is not counted, but named
                    sent = most - least
                    # (cast: the journal's action_started dicts are untyped; a dose's names its reagent)
                    cut = ev.at_resolution(ev.DispenseCancelled(
                        time=t, action_id=aid, reagent=cast(str, a.get("reagent")), volume_ml=least,
                        requested_ml=a.get("volume_ml"), estimated=True, unconfirmed_ml=most - least,
                        reason="the run died during the dose; rebuilt from its valve events")).to_json()
                    decisions.append(cut)
                    replay.events.append(cut)
            delivered = ledger.delivered_for(events + decisions, aid)
            asked = ledger.requested_for(events, aid) or 0.0
            if accepted:  # the node's volume now (an accepted change), not what the old tree asked
                asked = _accepted_volume(accepted["nodes"], aid, asked)
            if interrupted == "rest" and a.get("kind") == "dispense" and asked - delivered < REST_MIN_ML:
                choice = "done"  # nothing (measurable) is missing
            else:
                choice = interrupted
            if choice == "done":
                # as if it had finished: its effects (a relay's state) are restored with it; a dose counts
                # what it delivered (its dispense_cancelled), never what it asked for
                done = ev.parse(dict(a, event=ev.ActionFinished.EVENT, ok=True, marked_done=True)).to_json()
                replay.finished[aid] = done
                replay.events.append(done)
                decision = dict(done, event=ev.InterruptedMarkedDone.EVENT, time=t)
                if a.get("kind") == "dispense":  # counted by its dispense_cancelled, not again here
                    decision.update(delivered_ml=delivered, requested_ml=asked)
                    decision.pop("volume_ml", None)
                    if sent > 0:  # the operator says the dose ran: the opening that was sent ran too
                        decision.update(delivered_ml=delivered + sent, assumed_ml=sent)
                decision_line = ev.at_resolution(ev.parse(decision)).to_json()
                decisions.append(decision_line)
                replay.events.append(decision_line)  # (the resumed run's totals count its assumed_ml)
            elif choice == "rest" and a.get("kind") == "dispense":
                replay.finished.pop(aid, None)
                replay.rest[aid] = round(asked - delivered, 6)
                decisions.append(ev.at_resolution(ev.InterruptedRest(
                    time=t, action_id=aid, kind="dispense", reagent=cast(str, a.get("reagent")), delivered_ml=delivered,
                    rest_ml=replay.rest[aid])).to_json())
            else:  # redo (and rest of an action that is not a dose: it is done again)
                replay.finished.pop(aid, None)
                replay.rest.pop(aid, None)
                decisions.append(ev.InterruptedRedo(time=t, action_id=aid, kind=cast(str, a.get("kind"))).to_json())
        # the decision goes into the journal (after its torn tail, if a kill left one) before anything else
        write_clean_journal(folder, raw + head + decisions)
        replay.session_lines = head + decisions
    elif head:
        write_clean_journal(folder, raw + head)
        replay.session_lines = head
    return run_protocol(options, out=out, err=err, replay=replay, folder=folder, lock=lock)
