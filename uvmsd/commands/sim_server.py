"""`uvmsd sim-server [-c FILE]`: the simulated ODIN in its own process, in real time, as an
autopilot over MAVLink and MIT-mode joint nodes over CAN (the config's ``backend`` section
says where: the sim takes the other end of ``backend.mavlink.url`` and joins the CAN buses,
re-joining one that fails, e.g. a canhub restarted).

stdout carries JSON lines: ``ready`` (MAVLink URL, boot time) and, at exit, ``final``: the true
state, ``counters`` (among them ``reconnects``), per node ``max_abs_tau_ff`` (the largest
|torque feed-forward| it decoded, N m) and ``max_abs_tau`` (the largest |torque| applied, N m),
and the ``trace``."""

from __future__ import annotations

import argparse
import json
import signal
import sys

from . import add_config_argument, load, port, rate, seconds

NAME = "sim-server"
HELP = "the simulated ODIN as a separate process: MAVLink autopilot + CAN joint nodes"


def _rate(text: str) -> tuple[str, float]:
    name, sep, hz = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return name.strip().upper(), float(hz)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=HZ, found {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    parser.add_argument("--mavlink", metavar="URL",
                        help="the autopilot's pymavlink URL (default: the other end of "
                        "backend.mavlink.url, e.g. udpin:0.0.0.0:14550 -> "
                        "udpout:127.0.0.1:14550)")
    parser.add_argument("--can-port", type=port, metavar="PORT",
                        help="override the port of every socketcand bus")
    parser.add_argument("--rate", type=_rate, action="append", default=[], metavar="NAME=HZ",
                        help="initial message rate, e.g. ATTITUDE=50 (ATTITUDE, "
                        "LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ODOMETRY; 0 = off)")
    parser.add_argument("--scenario", help="start at this scenario's initial state")
    parser.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    parser.add_argument("--duration", type=seconds, help="stop after S seconds (default: run)")
    parser.add_argument("--trace-hz", type=rate, default=0.0,
                        help="record the true tool point at this rate; printed at exit")


def main(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from sim.hil_server import DEFAULT_RATES, HilServer, ServerOptions, counterpart_url
    from sim.priority import PLANT_PRIORITY, as_hardware
    from uvmsd.errors import UvmsError

    as_hardware(PLANT_PRIORITY)  # before any thread starts

    cfg = load(args.config)
    if args.can_port is not None:
        buses = tuple(dataclasses.replace(b, port=args.can_port) if b.interface == "socketcand"
                      else b for b in cfg.backend.can.buses)
        can_cfg = dataclasses.replace(cfg.backend.can, buses=buses)
        cfg = dataclasses.replace(cfg, backend=dataclasses.replace(cfg.backend, can=can_cfg))
    try:
        url = args.mavlink or counterpart_url(cfg.backend.mavlink.url)
    except ValueError as e:
        print(f"sim-server: {e}", file=sys.stderr)
        return 2
    rates = dict(DEFAULT_RATES)
    for name, hz in args.rate:
        if name not in rates:
            print(f"sim-server: --rate: unknown message {name}", file=sys.stderr)
            return 2
        rates[name] = hz
    eta0 = q0 = None
    if args.scenario:
        from sim.backend import passive_equilibrium
        from uvmsd.model import build_model
        from uvmsd.scenario import load_scenario

        sc = load_scenario(args.scenario, cfg)
        q0 = np.array(sc.initial.q, float) if sc.initial.q else None
        eta0 = np.array(sc.initial.eta, float)
        if sc.initial.equilibrium:
            model = build_model(cfg.plant)
            eta0 = passive_equilibrium(model, np.zeros(model.n) if q0 is None else q0, eta0)
    server = HilServer(cfg, ServerOptions(url, rates, seed=args.seed,
                                                    trace_hz=args.trace_hz), eta0, q0)
    try:
        server.open()
    except (UvmsError, OSError) as e:
        print(f"sim-server: {e}", file=sys.stderr)
        server.close()
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    print(json.dumps({"event": "ready", "mavlink": url, "boot_monotonic": server.boot}),
          flush=True)
    try:
        server.run(args.duration)
    finally:
        final = {"event": "final", **server.truth(), "counters": server.counters,
                 "max_abs_tau_ff": server.max_abs_tau_ff, "max_abs_tau": server.max_abs_tau,
                 "trace": server.trace}
        server.close()
    print(json.dumps(final), flush=True)
    return 0
