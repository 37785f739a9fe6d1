"""`gfbench` command line: thin shells around library code."""
import argparse
import sys


def _cmd_profiles(args):
    from bench.profile import list_profiles
    for name, description, path in list_profiles():
        print(f"{name:24s} {description}  ({path})")
    return 0


def _cmd_benchmark(args):
    from gfbench.benchmarks import run_all
    run_all(args.profile)
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="gfbench", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("profiles", help="list the bundled flight profiles")
    s.set_defaults(func=_cmd_profiles)
    s = sub.add_parser("benchmark", help="speed figures beside their baselines (make bench)")
    s.add_argument("--profile", default=None, help="profile name or TOML path (default profile)")
    s.set_defaults(func=_cmd_benchmark)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
