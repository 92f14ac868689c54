"""The telemetry commands of ``ros2-pilco`` (record, plot, dashboard) and their launcher processes."""

from __future__ import annotations

import argparse
from pathlib import Path

DEFAULT_PORT = 8080


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``record``, ``plot`` and ``dashboard`` to the ``ros2-pilco`` sub-commands."""
    from ros2_pilco.telemetry import recorder

    fmt = argparse.ArgumentDefaultsHelpFormatter
    sp = sub.add_parser("record", help="record the system's topics to an MCAP file (ROS 2 bag format)",
                        formatter_class=fmt, description=recorder.__doc__.split("\n\n")[1].replace("\n", " "))
    recorder.add_arguments(sp)
    sp.set_defaults(func=lambda a: recorder.run(a))

    sp = sub.add_parser("plot", help="draw the learning-curve, chi-squared and sigma-hat figures of a recording",
                        formatter_class=fmt,
                        description="Reads an MCAP recording (complete, or cut short by a crash) and writes "
                                    "learning_curve.png (one per learning session), sigma_tracking.png, chi2.png "
                                    "and cost_over_time.png, the figures `learn` and `adapt` draw.")
    sp.add_argument("recording", help="MCAP file written by `ros2-pilco record`")
    sp.add_argument("--out", default=None, help="output directory (default: beside the recording, <name>_plots)")
    sp.add_argument("--namespace", default=None, help="namespace of the recorded system (default: from the file)")
    sp.set_defaults(func=_plot)

    sp = sub.add_parser("dashboard", help="serve a live view of the running system on localhost",
                        formatter_class=fmt,
                        description="An rclpy node and a web server in one process: open the printed address in "
                                    "a browser. Everything it serves is packaged: no internet needed.")
    sp.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (0: any free port)")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (localhost only by default)")
    sp.add_argument("--namespace", default="/pilco", help="namespace of the system to show")
    sp.add_argument("--scenario", default=None, help="scenario name/file (pole length for the drawing)")
    sp.add_argument("--history", type=float, default=600.0, help="seconds of chi-squared / sigma-hat history kept")
    sp.set_defaults(func=_dashboard)


def _plot(args: argparse.Namespace) -> int:
    from ros2_pilco.telemetry.replay import plot_recording

    path = Path(args.recording)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    out = Path(args.out) if args.out else path.with_name(path.stem + "_plots")
    for line in plot_recording(path, out, namespace=args.namespace):
        print(line, flush=True)
    return 0


def _dashboard(args: argparse.Namespace) -> int:
    from ros2_pilco.telemetry.dashboard import run

    return run(host=args.host, port=args.port, namespace=args.namespace, scenario=args.scenario,
               history_seconds=args.history)


def add_launch_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--record", metavar="FILE.mcap", default=None,
                    help="also run the recorder (`ros2-pilco record`) into this MCAP file; it starts first and "
                         "stops last, so it sees the whole run")
    sp.add_argument("--dashboard", nargs="?", type=int, const=DEFAULT_PORT, default=None, metavar="PORT",
                    help=f"also serve the live dashboard on localhost (port {DEFAULT_PORT} unless given)")


def launch_specs(args: argparse.Namespace) -> tuple[list, list]:
    """(processes to start before the nodes, after them) for ``launch --record/--dashboard``
    (the launcher's :func:`~ros2_pilco.launcher.describe_tools`, as the launch file)."""
    from ros2_pilco.launcher import describe_tools, tool_specs

    ns = args.namespace if args.namespace.startswith("/") else "/" + args.namespace
    return tool_specs(describe_tools(args.record, args.dashboard, namespace=ns, scenario=args.scenario), ns)
