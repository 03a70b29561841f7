"""`python -m vdx.plot RUN_DIR [RUN_DIR ...] [--out FILE.png] [--metric M] [--labels ...]`

Learning curves (mean and min-max range over seeds against environment steps), one line per run
(per setting for a grid sweep) labelled by its config name (or --labels; repeated names: the
config fields the runs differ in, else the workdir name), the legend below the axes, reference
lines where the env defines them (the cliff walk's optimum and cliff path). Writes FILE.png (default: RUN_DIR/<metric>.png for
one run, ./<metric>.png for several) and prints its path. Exit status 2 on a bad argument.
"""

from __future__ import annotations

import sys

from vdx import console, plots


def main(argv: list[str] | None = None) -> int:
    parser = console.ArgumentParser(prog="python -m vdx.plot", description=__doc__.split("\n\n")[1])
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories (workdirs)")
    parser.add_argument("--out", default=None, help="output image (png, pdf, svg)")
    parser.add_argument("--metric", default=None,
                        help="metric of metrics.jsonl (default: eval_success_any, else eval_return; "
                             "imitation: eval_normalized_return, else eval_demo_distance)")
    parser.add_argument("--labels", nargs="+", default=None, help="one label per run")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)
    try:
        out = plots.plot_runs(args.runs, args.out, args.metric, args.labels, args.title)
    except plots.PlotError as e:
        print(f"vdx.plot: error: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
