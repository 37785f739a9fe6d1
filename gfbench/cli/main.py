"""`gfbench` command line: thin shells around library code.

  gfbench profiles                       list the bundled flight profiles
  gfbench benchmark [--profile P]        speed figures beside their baselines (make bench)
  gfbench fly PROFILE [--seed N ...]     a whole run: router, nav, recorder, bench; score
  gfbench router [--listen ENDPOINT]     a zenoh router for runs started by hand
  gfbench bench PROFILE --seed N --run-id ID    the JSBSim + sensors process (publishes)
  gfbench nav --run-id ID                the GF-INS process
  gfbench record --run-id ID --out F.mcap     the recorder process
  gfbench watch --run-id ID [--foxglove [HOST:]PORT]  serve a run on the bus to Foxglove
  gfbench mavlink-bridge --run-id ID [--udp HOST:PORT | --serial DEV[:BAUD]] [--nav]
                                                         a run's MAVLink frames to/from a board
  gfbench score LOG.mcap [--json]        accuracy and consistency of a run against its truth
  gfbench replay LOG.mcap [-o NEW.mcap] [--filter M] [--config F]   the nav on a log's sensors
  gfbench review A.mcap [B.mcap] [-o DIR]       HTML report of a run, or two overlaid
  gfbench view LOG.mcap [--layout F.json]      open a run log in Foxglove, or say how
  gfbench regress [PROFILE ...] [--seed N ...]  every profile against the repo's baseline
  gfbench montecarlo PROFILE --runs N    N seeds of a profile: ANEES, RMS vs sigma, PCRB
  gfbench sweep SPEC.toml [-o DIR]       a design study: a grid of profile keys x seeds
  gfbench --version                      the package version and its git commit
"""
import argparse
import importlib
import os
import sys

from gfbench import package_version, source_commit


def _cmd_profiles(args):
    from bench.profile import list_profiles
    for name, description, path in list_profiles():
        print(f"{name:24s} {description}  ({path})")
    return 0


def _cmd_benchmark(args):
    from gfbench.perf.benchmarks import run_all
    run_all(args.profile)
    return 0


EXIT_SIGPIPE = 141          # what a shell reports for a process a SIGPIPE ended

_PROCESSES = {   # subcommand: (module with add_arguments(parser) and run(args), help)
    'fly': ('gfbench.cli.fly', 'fly a profile: embedded router, nav, recorder and bench; '
                           'prints a score summary and the MCAP path'),
    'router': ('gfbench.bus.router', 'run a zenoh router until interrupted'),
    'bench': ('gfbench.procs.benchproc', 'simulate a profile and publish its sensor streams'),
    'nav': ('gfbench.procs.navproc', 'run the GF-INS on a run from the bus, publish its solution'),
    'record': ('gfbench.procs.recorder', 'record a run from the bus into an MCAP file'),
    'watch': ('gfbench.procs.watch', 'serve a run on the bus live to Foxglove (WebSocket)'),
    'mavlink-bridge': ('gfbench.procs.bridge', "relay a run's MAVLink frames to/from UDP or a "
                                            "serial line; --nav: a board as the nav"),
    'score': ('gfbench.eval.score', 'score a run log: errors against truth, consistency'),
    'replay': ('gfbench.offline.replay', "re-run the nav on a log's recorded sensors; a new "
                                         'log, scored'),
    'review': ('gfbench.eval.review', 'HTML report with figures of a run log, or two overlaid'),
    'view': ('gfbench.cli.view', 'open a run log in Foxglove, or say how; its layout'),
    'regress': ('gfbench.eval.regress', 'every profile and seed against the regression baseline'),
    'montecarlo': ('gfbench.eval.montecarlo',
                   'many seeds of one profile: ANEES, RMS against sigma and '
                   'the posterior Cramer-Rao bound'),
    'compare': ('gfbench.eval.compare', 'the GF-INS against gyro INSs on every profile, with '
                                        'GPS and through outages (the README table)'),
    'sweep': ('gfbench.study.sweep', 'a design study: a grid over profile keys x seeds x '
                                     'INS, run offline, tabulated and plotted'),
}


class _Version(argparse.Action):
    """--version: worked out only when asked (it may run git)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the package version and its git commit, then exit")

    def __call__(self, parser, namespace, values, option_string=None):
        commit = source_commit()
        print(f"gfbench {package_version() or 'unknown (not installed)'}"
              + (f" (commit {commit})" if commit else ''))
        parser.exit()


def build_parser(command=None):
    """The parser; only the module of `command` is imported (the others cost each process
    up to a second of imports, matplotlib and all)."""
    p = argparse.ArgumentParser(prog="gfbench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--version', action=_Version)
    p.set_defaults(func=lambda args: _help(p))
    sub = p.add_subparsers(dest="command")
    s = sub.add_parser("profiles", help="list the bundled flight profiles")
    s.set_defaults(func=_cmd_profiles)
    s = sub.add_parser("benchmark", help="speed figures beside their baselines (make bench)")
    s.add_argument("--profile", default=None, help="profile name or TOML path (default profile)")
    s.set_defaults(func=_cmd_benchmark)
    for name, (module_name, help_text) in _PROCESSES.items():
        s = sub.add_parser(name, help=help_text,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        if name == command:
            module = importlib.import_module(module_name)
            s.description = module.__doc__
            module.add_arguments(s)
            s.set_defaults(func=module.run)
    return p


def _help(parser):
    """A bare `gfbench`: what it can do, and no error."""
    parser.print_help()
    return 0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith('-')), None)
    args = build_parser(command).parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader of stdout went away (`gfbench profiles | head -1`): nothing is wrong
        # here; stdout to /dev/null, so flushing it at exit does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
