"""Command lines `sspdqn-train` (also `python train.py`) and `sspdqn-report`: argparse over `experiment`.

Every `ExperimentConfig` field is a flag of the same name (`batch_size` is `--batch-size`); sweep axes take
comma lists (`--lr 1e-3,3e-4`). Values come from, in order: the preset, `--config FILE` (JSON or YAML), the
flags. Bad input ends with one line on stderr naming the flag and exit code 2, before JAX is imported; a run
that cannot start or go on (a file problem, a folder another run is writing), exit code 1; Ctrl-C (SIGINT) or
SIGTERM, exit code 130 or 143 with a line saying how to resume.
"""

import argparse
import os
import re
import signal
import sys
from pathlib import Path

from sspdqn_jax.config import experiment
from sspdqn_jax.config.experiment import DEFAULTS, PRESETS, SPECS, ConfigError, ExperimentConfig, flag
from sspdqn_jax.run import checks

PROG = "sspdqn-train"
# What a resumed run may still be told: the config fields of `checks.RESUME_MAY_CHANGE`, and how processes and
# caches are set up. Everything else comes from the run's config.json.
RESUME_OK = {*checks.RESUME_MAY_CHANGE, "stop_after_chunks", "compile_cache", "coordinator", "num_processes",
             "process_id"}  # fmt: skip


DESCRIPTION = """\
Train SS-PER-DQN and its baselines; every (sweep point x variant x reward mode x seed) is one agent and all
agents train in one compiled program. Values come from the preset, then --config FILE, then the flags; each
flag below states its allowed range and its value in each preset. The persistent JAX compilation cache
(--no-compile-cache) makes a second run of the same shapes skip compiling. docs/experiments.md."""


# A value that starts with a minus sign ("-10", "-1e-3", a sweep list "-10,-50"). argparse takes only a bare
# negative number for a value and reads "-10,-50" as an unknown flag; such a token after a flag is its value.
_NEGATIVE_VALUE = re.compile(r"^-\.?\d[^=\s]*$")


def attach_negative_values(args: list[str]) -> list[str]:
    """`--flag -10,-50` as `--flag=-10,-50`, so that a list of negative values reaches its flag."""
    out, i = [], 0
    while i < len(args):
        token = args[i]
        if (
            token.startswith("--")
            and "=" not in token
            and i + 1 < len(args)
            and _NEGATIVE_VALUE.match(args[i + 1])
        ):
            out.append(f"{token}={args[i + 1]}")
            i += 2
        else:
            out.append(token)
            i += 1
    return out


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage block
        raise ConfigError(message)

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(attach_negative_values(args), namespace)


def _preset_values(name: str) -> str:
    """The flag's value in each preset, as --help shows it."""
    vals = {}
    for p in PRESETS:
        d = {**DEFAULTS, **PRESETS[p]}
        v = d.get(name)
        vals[p] = SPECS[name].none if v is None else experiment._show(v)
    if name in experiment.GRID_ONLY:
        suffix = " with --env grid"
    elif name in experiment.LIDAR_ONLY:
        suffix = " with --env lidar"
    else:
        suffix = ""
    if len(set(vals.values())) == 1:
        return f"default: {next(iter(vals.values()))}{suffix}"
    return ", ".join(f"{p}: {v}" for p, v in vals.items()) + suffix


def build_parser() -> argparse.ArgumentParser:
    presets = "; ".join(
        f"'{p}': " + ", ".join(f"{flag(k)} {experiment._show(v)}" for k, v in d.items())
        for p, d in PRESETS.items()
    )
    p = _parser(PROG, DESCRIPTION)
    a = p.add_argument
    s = argparse.SUPPRESS  # only what the command line names reaches the namespace
    a(
        "--config",
        default=s,
        metavar="FILE",
        help="JSON or YAML mapping of fields to values; flags override it",
    )
    a(
        "--print-config",
        action="store_true",
        default=s,
        help="print the resolved config (JSON, --config's format) and exit",
    )
    a(
        "--preset",
        default=s,
        choices=tuple(PRESETS),
        help=f"where unset fields come from (default: small). {presets}",
    )
    for name, spec in SPECS.items():
        if name in ("preset", "figures", "progress", "tensorboard"):
            continue
        text = f"{spec.help}; {spec.allowed()} ({_preset_values(name)})"
        if spec.kind is bool and not spec.many:
            a(flag(name), action="store_true", default=s, help=text.replace("; true or false", ""))
        elif spec.kind is bool:
            a(flag(name), nargs="?", const="true", default=s, metavar="BOOL", help=text)
        else:
            a(flag(name), default=s, metavar=_metavar(spec), help=text)
    a("--no-figures", dest="figures", action="store_false", default=s, help="skip the figures")
    a("--no-progress", dest="progress", action="store_false", default=s, help="no progress bar")
    a("--no-tensorboard", dest="tensorboard", action="store_false", default=s,
      help="no TensorBoard event files (episodes.csv is still written)")  # fmt: skip
    a("--overwrite", action="store_true", default=s, help="replace an existing run folder")
    a("--resume", action="store_true", default=s, help="continue --out/--run-name from its last checkpoint, "
      "with every setting from its config.json")  # fmt: skip
    a("--no-compile-cache", dest="compile_cache", action="store_false", default=s,
      help=f"do not use the persistent JAX compilation cache (folder: {_cache_dir_text()})")  # fmt: skip
    a("--stop-after-chunks", default=s, metavar="N",
      help="stop after N chunks, as an interruption would (tests); an integer >= 0")  # fmt: skip
    a("--coordinator", default=s, metavar="HOST:PORT", help="with --distributed: process 0's address "
      "(default: $JAX_COORDINATOR_ADDRESS, else detected from SLURM/Open MPI)")  # fmt: skip
    a("--num-processes", default=s, metavar="N", help="with --distributed: number of processes (default: "
      "$JAX_NUM_PROCESSES, else detected)")  # fmt: skip
    a("--process-id", default=s, metavar="I", help="with --distributed: this process's index, 0 is the "
      "coordinator (default: $JAX_PROCESS_ID, else detected)")  # fmt: skip
    return p


def _parser(prog: str, description: str) -> argparse.ArgumentParser:
    return _Parser(prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter)


def _metavar(spec) -> str:
    if spec.choices:
        return "{" + ",".join(spec.choices) + "}" + (",..." if spec.many else "")
    return {int: "N", float: "X", str: "PATH"}[spec.kind] + (",..." if spec.many else "")


def _cache_dir_text() -> str:
    return "$XDG_CACHE_HOME/sspdqn-jax/jax-cache, else ~/.cache/sspdqn-jax/jax-cache"


def _convert(name: str, text: str):
    """A flag's text as the field's value; a ConfigError naming the flag when it does not parse."""
    spec = SPECS[name]
    parts = [t.strip() for t in text.split(",")] if spec.many else [text.strip()]
    out = []
    for t in parts:
        if spec.nullable and t.lower() in ("none", "null", ""):
            out.append(None)
        elif spec.kind is int:
            try:
                out.append(int(t))
            except ValueError:
                raise ConfigError(f"{flag(name)}={text}: not an integer; allowed: {spec.allowed()}") from None
        elif spec.kind is float:
            try:
                out.append(float(t))
            except ValueError:
                raise ConfigError(f"{flag(name)}={text}: not a number; allowed: {spec.allowed()}") from None
        elif spec.kind is bool:
            if t.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ConfigError(f"{flag(name)}={text}: not a bool; allowed: {spec.allowed()}")
            out.append(t.lower() in ("true", "1", "yes"))
        else:
            out.append(t)
    return tuple(out) if spec.many else out[0]


def _program() -> list[str]:
    """How this command line was started, for the provenance."""
    return ["python", "train.py"] if Path(sys.argv[0]).name == "train.py" else [PROG]


def _int_option(opts: dict, name: str, lo: int):
    if name not in opts:
        return None
    try:
        v = int(opts[name])
    except ValueError:
        v = None
    if v is None or v < lo:
        raise ConfigError(f"{flag(name)}={opts[name]}: not allowed; allowed: an integer >= {lo}")
    return v


def parse(argv=None) -> tuple[ExperimentConfig, dict, bool]:
    """(config, runtime options for `experiment.run`, print_config) from a command line; no JAX import."""
    ns = vars(build_parser().parse_args(argv))
    print_config = ns.pop("print_config", False)
    runtime_keys = ("resume", "overwrite", "compile_cache", "stop_after_chunks", "coordinator",
                    "num_processes", "process_id")  # fmt: skip
    runtime = {k: ns.pop(k) for k in runtime_keys if k in ns}
    file = ns.pop("config", None)
    fields = {k: (v if isinstance(v, bool) else _convert(k, v)) for k, v in ns.items()}
    options = dict(
        resume=runtime.get("resume", False),
        overwrite=runtime.get("overwrite", False),
        compile_cache=runtime.get("compile_cache", True),
        stop_after_chunks=_int_option(runtime, "stop_after_chunks", 0),
        coordinator=runtime.get("coordinator"),
        num_processes=_int_option(runtime, "num_processes", 1),
        process_id=_int_option(runtime, "process_id", 0),
        command=[*_program(), *(argv if argv is not None else sys.argv[1:])],
    )
    checks.check_resume(options["resume"], options["overwrite"], fields.get("run_name"))
    if options["resume"]:
        ignored = sorted(set(fields) - RESUME_OK) + (["config"] if file else [])
        if ignored:
            raise ConfigError(
                f"--resume takes every setting from the run's config.json; drop {flag(ignored[0])} (allowed "
                f"with --resume: --out, --run-name, --no-progress, --distributed and its process flags)"
            )
        out = fields.get("out", DEFAULTS["out"])
        config = experiment.load_config(Path(out) / fields["run_name"])
        config = config.replace(**{k: v for k, v in fields.items() if k in checks.RESUME_MAY_CHANGE})
        return config, options, print_config
    base = experiment.load_file(file) if file else {}
    if isinstance(
        base.get("experiment"), dict
    ):  # a run folder's config.json: run that again, under a new name
        base = {k: v for k, v in base["experiment"].items() if k != "run_name"}
    base = {
        k: v for k, v in experiment.drop_retired(base, f"--config={file}").items() if k != "schema_version"
    }
    unknown = sorted(set(base) - set(SPECS))
    if unknown:
        raise ConfigError(f"--config={file}: unknown field {unknown[0]!r}")
    config = ExperimentConfig(**{**base, **fields})
    return config, options, print_config


def run_cli(argv=None):
    """Parse, validate (no JAX yet), run; returns the `runner.RunResult`. Errors propagate as exceptions."""
    config, options, print_config = parse(argv)
    if print_config:
        print(config.to_json())
        return None
    checks.check_output(config)  # before JAX loads: bad input fails in well under a second
    if config.run_name:
        checks.check_names(Path(config.out) / config.run_name, "--run-name")
    from sspdqn_jax.agents import tasks
    from sspdqn_jax.run import interrupts

    # JAX's extension modules (nanobind) build Python enums while they load and cannot unwind an exception
    # raised there: a signal during the import would abort the process. It is held until the import is done.
    with interrupts.deferred():
        tasks.check_available(config.env)  # a missing extra is bad input too, found before JAX loads
        from sspdqn_jax import api  # imports JAX

    return api.run(config, **options)


def train_main(argv=None) -> int:
    """`sspdqn-train`: exit code 0 (done), 1 (the run cannot start or go on), 2 (bad input), 130 (Ctrl-C,
    SIGINT) or 143 (SIGTERM), each but 0 with one line on stderr.

    As the program (`argv` None) an interrupted run ends with `os._exit` once its line is printed and its
    files are closed: the interpreter's teardown (module finalizers, JAX's and orbax's threads) has nothing
    left to do that the run needs, and is where a signal at the wrong moment can still crash."""
    from sspdqn_jax.run import interrupts

    previous = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    interrupts.install()
    try:
        code = _train_main(argv)
    except KeyboardInterrupt as e:  # a signal outside the run (parsing, printing the table)
        print(f"{PROG}: interrupted", file=sys.stderr)
        code = 128 + getattr(e, "signum", signal.SIGINT)
    finally:
        if argv is None:
            interrupts.ignore()  # the program ends here: a late signal must not raise past this point
        else:
            for s, h in previous.items():
                signal.signal(s, h)
    if argv is None and code >= 128:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _train_main(argv) -> int:
    try:
        result = run_cli(argv)
    except ConfigError as e:
        print(f"{PROG}: error: {e.cli_message()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"{PROG}: {getattr(e, 'message', 'interrupted')}", file=sys.stderr)
        return 128 + getattr(e, "signum", signal.SIGINT)
    except BrokenPipeError:  # stdout closed by its reader (`--print-config | head`): nothing left to say
        _silence_stdout()
        return 141  # 128 + SIGPIPE, what a shell reports for a writer whose pipe closed
    except _run_errors() as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # a file the run could not write or read (disk full, permissions, ...)
        print(f"{PROG}: error: {_os_error_line(e)}", file=sys.stderr)
        return 1
    if result is not None and result.wrote:
        print(f"\nwrote {result.run_dir}  (training {result.train_seconds:.0f} s)")
        print((result.run_dir / "table.md").read_text())
    return 0


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush of a closed pipe raises nothing."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _os_error_line(e: OSError) -> str:
    where = f"{e.filename}: " if e.filename else ""
    return f"{where}{e.strerror or e}"


def _run_errors():
    from sspdqn_jax.analysis.runs import ReportError
    from sspdqn_jax.run.runner import RunError

    return (RunError, ReportError)


def report_main(argv=None) -> int:
    """`sspdqn-report RUN_DIR`: rewrite a run folder's summary, table and figures from its saved data."""
    p = _parser(
        "sspdqn-report", "Rewrite a run folder's summary.json, table.md and figures from its saved data."
    )
    p.add_argument("run_dir", help="a run folder written by sspdqn-train")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    try:
        args = p.parse_args(argv)
    except ConfigError as e:
        print(f"sspdqn-report: error: {e.cli_message()}", file=sys.stderr)
        return 2
    from sspdqn_jax.analysis import report, runs

    try:
        runs.refuse_if_written(Path(args.run_dir))
        report.make_report(args.run_dir, figures=not args.no_figures)
        table = (Path(args.run_dir) / "table.md").read_text()
    except runs.ReportError as e:
        print(f"sspdqn-report: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"sspdqn-report: error: {_os_error_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            "sspdqn-report: interrupted (every file it writes is replaced whole or not at all)",
            file=sys.stderr,
        )
        return 130
    try:
        print(table)
    except BrokenPipeError:  # `sspdqn-report RUN | head`: the files are written, the reader has had enough
        _silence_stdout()
        return 141
    return 0


if __name__ == "__main__":
    sys.exit(train_main())
