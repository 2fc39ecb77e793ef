"""``bt-lab``: the command line. Thin: every command is a call into the run, tree or learning layers.

This is the one argument parser of bt-lab: ``validate``, ``schema``, ``report`` and ``view`` are its
subcommands like the others, and call plain functions. Exit status (docs/cli.md): 0 success, 1 a run that
failed or was aborted (or a plan that failed), 2 bad input or usage (with ``path:line:col`` messages on
stderr and never a traceback; ``bt-lab`` alone prints the usage and exits 2), 3 a resume that needs
``--interrupted``. Imports are lazy: ``bt-lab validate`` loads neither pinocchio nor OpenCV
(``benchmarks/validate_startup.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable

from bt_lab import __version__

__all__ = ["main"]


#: --speed's range: the simulated clock at 1/100 to 1000 times real time. Faster, a few ms of the wall
#: clock's scheduling jitter are more run-clock seconds than a probe's 30 s timeout (the default clock,
#: without --speed, jumps from deadline to deadline and is the fast way)
SPEED_RANGE = (0.01, 1000.0)


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    lo, hi = SPEED_RANGE
    if not (lo <= value <= hi):  # also refuses inf and nan
        raise argparse.ArgumentTypeError(f"must be from {lo:g} to {hi:g} (times real time), got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value < 2 ** 32:
        raise argparse.ArgumentTypeError(f"must be from 0 to {2 ** 32 - 1}, got {text}")
    return value


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="bt-lab",
        description="Behaviour-tree protocols for robotic chemistry: skills learned from one demonstration, "
                    "planned with ScLERP + RMRC on a Franka Panda, run against a simulated lab or the real bench.")
    ap.add_argument("--version", action="version", version=f"bt-lab {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser("run", help="run a protocol (default: the simulated lab)")
    run.add_argument("file", metavar="FILE", help="protocol file (YAML)")
    run.add_argument("--lab", metavar="LAB", help="lab file (default: devices/sim_lab.yaml)")
    run.add_argument("--out", metavar="DIR", help="run folder (default: a new folder under runs/)")
    clock = run.add_mutually_exclusive_group()
    clock.add_argument("--speed", metavar="FACTOR", type=_speed,
                       help="run the simulated clock at FACTOR times real time instead of jumping")
    clock.add_argument("--realtime", action="store_true", help="use the wall clock (real hardware)")
    run.add_argument("--step", action="store_true",
                     help="hold before each world-changing action: Enter starts it, q stops the run")
    run.add_argument("--skills", metavar="DIR", help="skill library (default: skills/)")
    run.add_argument("--quiet", action="store_true", help="print nothing but errors")
    run.add_argument("--json", action="store_true",
                     help="write the journal's events on stdout, one JSON object a line, and nothing else")
    run.add_argument("--seed", type=_seed, default=0, help="seed of the simulated lab's noise (0 to 2^32-1)")
    run.add_argument("--fault", metavar="NAME@TIME", action="append", default=[],
                     help="inject a fault in the simulated lab at a run-clock time: serial-disconnect, "
                          "ph-dropout, camera-fail, robot-stop or missed-grasp, e.g. ph-dropout@20min; "
                          "camera-fail and ph-dropout take a duration: camera-fail@10min+2min (repeatable)")
    run.add_argument("--include-path", metavar="DIR", action="append", default=[],
                     help="a folder the protocol's includes may also read from (repeatable)")
    run.add_argument("--viz", action="store_true", help="show the run live in meshcat (127.0.0.1 only)")
    run.add_argument("--no-preflight", action="store_true", help=argparse.SUPPRESS)

    resume = sub.add_parser("resume", help="continue a run that was killed, without repeating what finished")
    resume.add_argument("dir", metavar="DIR", help="the run folder")
    resume.add_argument("--interrupted", choices=("done", "redo", "rest"),
                        help="how to treat an action that started and did not finish (a dispense killed "
                             "halfway): count it as done (a dose: what it delivered), do it again, or "
                             "(a dose) deliver only the rest")
    resume.add_argument("--include-path", metavar="DIR", action="append", default=[], help="as for run")
    resume.add_argument("--accept-changes", action="store_true",
                        help="go on although the tree, its files or the lab changed since the run started "
                             "(nodes are matched by their path and parameters)")
    resume.add_argument("--speed", metavar="FACTOR", type=_speed, help="as for run")
    resume.add_argument("--quiet", action="store_true", help="as for run")
    resume.add_argument("--json", action="store_true", help="as for run")
    resume.add_argument("--fault", metavar="NAME@TIME", action="append", default=[], help="as for run")

    plan = sub.add_parser("plan", help="pre-flight only: plan every motion for the lab's object poses")
    plan.add_argument("file", metavar="FILE")
    plan.add_argument("--lab", metavar="LAB")
    plan.add_argument("--skills", metavar="DIR")

    report = sub.add_parser("report", help="(re)write a run folder's report.html",
                            description="(Re)write a run folder's report.html.")
    report.add_argument("folder", metavar="DIR", help="a run folder (it holds journal.jsonl)")
    view = sub.add_parser("view", help="write and show a run's 3D view (scene.html)",
                          description="Write and open the run's 3D view (scene.html).")
    view.add_argument("dir", metavar="DIR", help="a run folder (bt-lab run --out DIR)")
    view.add_argument("--open", action="store_true", help="open the page in the web browser")
    view.add_argument("--lab", metavar="LAB", help="the lab file (default: the one the run's journal names)")
    view.add_argument("--force", action="store_true", help="write scene.html even when it is up to date")

    validate = sub.add_parser("validate", help="check protocol and lab files",
                              description="Check protocol files (and lab files) and report every problem.")
    validate.add_argument("files", nargs="+", metavar="FILE", help="protocol or lab files")
    validate.add_argument("--lab", metavar="LAB", help="check names against this lab file")
    validate.add_argument("--include-path", metavar="DIR", action="append", default=[],
                          help="a folder includes may also read from (besides the protocol's own)")
    validate.add_argument("--skills", metavar="DIR",
                          help="check skill names against this library (default: skills/)")
    schema = sub.add_parser("schema", help="print the JSON Schema of protocol files",
                            description="Print the JSON Schema of protocol files.")
    schema.add_argument("--lab", metavar="LAB", help="list the lab's names for completion")

    init = sub.add_parser("init", help="write a starter project (a lab file, the skills, the trees) into DIR",
                          description="Write a starter project into DIR: devices/sim_lab.yaml, skills/, "
                                      "trees/ and a README. Inside DIR, bt-lab run trees/magnetite.yaml "
                                      "uses them.")
    init.add_argument("dir", metavar="DIR", help="the project folder (made when missing; must be empty)")
    init.add_argument("--force", action="store_true",
                      help="write the starter files into a folder that is not empty (over files of the "
                           "same name; nothing else is touched)")

    show = sub.add_parser("show", help="print a protocol's tree")
    show.add_argument("file", metavar="FILE")
    show.add_argument("--lab", metavar="LAB")
    show.add_argument("--dot", action="store_true", help="Graphviz dot instead of the unicode tree")

    skills = sub.add_parser("skills", help="the skill library")
    ssub = skills.add_subparsers(dest="skills_command", metavar="SUBCOMMAND")
    learn = ssub.add_parser("learn", help="learn (again) a skill from the demonstration in FOLDER")
    learn.add_argument("folder", metavar="FOLDER")
    lst = ssub.add_parser("list", help="each skill's objects, segments and guiding poses")
    lst.add_argument("--library", metavar="DIR", help="skill library folder (default: skills/)")

    devices = sub.add_parser("devices", help="the lab's devices")
    dsub = devices.add_subparsers(dest="devices_command", metavar="SUBCOMMAND")
    check = dsub.add_parser("check", help="open each device of the lab, read it once, print a table")
    check.add_argument("--lab", metavar="LAB", help="lab file (default: devices/sim_lab.yaml)")
    return ap


def _report(exc, err) -> int:
    """Located problems of a ConfigError, one per line, exit 2."""
    problems = getattr(exc, "problems", None)
    if problems:
        for p in problems:
            print(str(p), file=err)
    else:
        print(str(exc), file=err)
    return 2


def main(argv=None, *, out=None, err=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    for name in ("stdout", "stderr"):  # started without one (>&-): write nowhere rather than fail
        if getattr(sys, name) is None:
            import os

            setattr(sys, name, open(os.devnull, "w", encoding="utf-8"))  # the process's own, for its life
    out, err = out or sys.stdout, err or sys.stderr
    ap = _parser()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            args, extra = ap.parse_known_args(argv)
            if args.command == "validate":  # files may come after the options: validate a.yaml --lab L b.yaml
                args.files += [a for a in extra if not a.startswith("-")]
                extra = [a for a in extra if a.startswith("-")]
            if extra:
                ap.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:
        return 0 if exc.code in (0, None) else 2
    if args.command is None:
        ap.print_usage(err)
        print("bt-lab: error: say which command (bt-lab --help lists them)", file=err)
        return 2
    try:
        return _dispatch(args, ap, out, err)
    except KeyboardInterrupt:
        print("interrupted", file=err)
        return 1
    except BrokenPipeError:  # the output went to a pipe that closed (| head): not an error of ours
        _drop_stdout()
        return 0


def _drop_stdout() -> None:
    """stdout's reader has gone: point it at /dev/null, so the interpreter's last flush cannot fail."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):  # not a real file (a test's stream)
        pass


def _dispatch(args, ap, out, err) -> int:
    if args.command == "validate":
        from bt_lab.tree.loader import validate_command

        more_checks: Callable[..., list] | None = None
        if args.lab:  # with --lab, the chemistry too (numpy's import is paid only then)
            from bt_lab.run.volumes import validate_volumes as more_checks
        return validate_command(args.files, lab=args.lab, include_paths=args.include_path, skills=args.skills,
                                stdout=out, stderr=err, more_checks=more_checks)
    if args.command == "schema":
        from bt_lab.tree.loader import schema_command

        return schema_command(lab=args.lab, stdout=out, stderr=err)
    if args.command == "report":
        from bt_lab.run.report import report_command

        return report_command(args.folder, out, err)
    if args.command == "view":
        from bt_lab.run.view import view_command

        return view_command(args.dir, open_browser=args.open, lab=args.lab, force=args.force, out=out, err=err)
    if args.command == "init":
        from bt_lab.run.init import InitError, init_project

        try:
            written = init_project(args.dir, force=args.force)
        except InitError as exc:
            print(f"bt-lab init: {exc}", file=err)
            return 2
        except OSError as exc:
            print(f"bt-lab init: {exc.filename or args.dir}: {exc.strerror or exc}", file=err)
            return 2
        print(f"a starter project in {args.dir}: {len(written)} files and folders "
              "(devices/sim_lab.yaml, skills/, trees/, README.md)", file=out)
        print(f"next: cd {args.dir} && bt-lab run trees/magnetite.yaml", file=out)
        return 0

    from bt_lab.config.located import ConfigError

    if args.command in ("run", "resume"):
        from bt_lab.tree.loader import add_include_paths

        add_include_paths(args.include_path)
        from bt_lab.run.session import Interrupted, PreflightFailed, RunOptions, parse_fault, resume_run, run_protocol

        try:
            faults = [parse_fault(f) for f in args.fault]
        except ValueError as exc:
            print(f"bt-lab {args.command}: {exc}", file=err)
            return 2
        try:
            if args.command == "run":
                options = RunOptions(protocol=args.file, lab=args.lab, out=args.out, speed=args.speed,
                                     realtime=args.realtime, step=args.step, skills=args.skills,
                                     quiet=args.quiet, json=args.json, seed=args.seed, faults=faults,
                                     preflight=not args.no_preflight, viz=args.viz)
                outcome, folder = run_protocol(options, out=out, err=err)
            else:
                outcome, folder = resume_run(args.dir, interrupted=args.interrupted, out=out, err=err,
                                             speed=args.speed, quiet=args.quiet, faults=faults,
                                             accept_changes=args.accept_changes, as_json=args.json)
        except ConfigError as exc:
            return _report(exc, err)
        except PreflightFailed as exc:
            for p in exc.problems:
                print(str(p), file=err)
            print(f"the run did not start: a motion cannot be planned or collides (journal in {exc.folder})", file=err)
            return 2
        except Interrupted as exc:
            print(str(exc), file=err)
            print("check the bench, then: bt-lab resume DIR --interrupted done   (it happened; a dose counts "
                  "what it delivered)\n"
                  "                   or: bt-lab resume DIR --interrupted rest   (a dose: deliver what is "
                  "missing)\n"
                  "                   or: bt-lab resume DIR --interrupted redo   (do it again)", file=err)
            return 3
        status = 0 if outcome.status == "success" else 1
        try:
            print(f"{outcome.status}{': ' + outcome.reason if outcome.reason else ''} "
                  f"(run clock {outcome.ended:.1f} s) -> {folder}",
                  file=err if args.json else out, flush=True)  # with --json, stdout holds only the events
        except BrokenPipeError:  # the reader left (| head): the run's status stands, the journal has it
            _drop_stdout()
        return status

    if args.command == "plan":
        from bt_lab.robot import Panda
        from bt_lab.run.preflight import preflight
        from bt_lab.run.session import RunOptions, prepare

        try:
            lab, skills, protocol = prepare(RunOptions(protocol=args.file, lab=args.lab, skills=args.skills))
        except ConfigError as exc:
            return _report(exc, err)
        from bt_lab.run.volumes import check_volumes

        volumes = check_volumes(protocol, lab)  # the chemistry: fills, reservoirs, what is under each spout
        for w in volumes.warnings:
            print(f"warning: {w}", file=err)
        for p in volumes.problems:
            print(str(p), file=err)
        panda = Panda(tcp=lab.robot.tcp)
        checks = preflight(protocol, lab, skills, panda, panda.q_ready)
        for c in checks:
            print(c.line(), file=out)
        failed = [c for c in checks if not c.ok]
        for c in failed:
            print(f"{c.where}: {c.name}: {c.problem}", file=err)
        print(f"{len(checks) - len(failed)}/{len(checks)} motions planned from the ready pose and "
              "collision-free", file=out)
        return 1 if failed or volumes.problems else 0

    if args.command == "show":
        import py_trees

        from bt_lab.config.lab import default_lab_path, load_lab
        from bt_lab.tree.loader import load_protocol

        try:
            lab = load_lab(args.lab or default_lab_path())
            protocol = load_protocol(args.file, lab=lab)
            root = _display_tree(protocol.root)
        except ConfigError as exc:  # a build that fails (check_builds has already said so when loading)
            return _report(exc, err)
        if args.dot:
            print(py_trees.display.dot_tree(root).to_string(), file=out)
        else:
            print(py_trees.display.unicode_tree(root), file=out)
        return 0

    if args.command == "skills":
        from bt_lab.learning.commands import skills_learn, skills_list
        from bt_lab.learning.library import default_skills_path

        if args.skills_command == "learn":
            return skills_learn(args.folder)
        if args.skills_command == "list":
            return skills_list(args.library or default_skills_path())
        print("bt-lab skills: say 'learn FOLDER' or 'list'", file=err)
        return 2

    if args.command == "devices":
        from bt_lab.run.devices_check import main_devices

        return main_devices(args, out, err)
    ap.print_help(err)
    return 2


def _display_tree(spec):
    """The protocol's py_trees tree, built by the one builder with no bench opened (nothing is ticked); a
    node whose build reads the bench is shown by its name."""
    import py_trees

    from bt_lab.tree.builder import build_tree, unopened_context

    def stand_in(node_spec):
        return py_trees.behaviours.Dummy(name=node_spec.name)

    return build_tree(spec, unopened_context(), stand_in=stand_in)


if __name__ == "__main__":
    raise SystemExit(main())
