"""The mutation score per module from ``mutmut results --all true`` (``make mutate``; not a test).

Reads the result lines (``    name: status``) on stdin and prints a Markdown table: killed
(and timed out), survived, not covered by the socket-free tests, not run yet, and the score
``killed / (killed + survived)``. ``drivers/can.py`` is split into its codec (the frame
layout, scaling, bus load and DBC: what the socket-free tests reach) and the rest (the bus
threads, which the socket tests exercise). ``--survivors`` lists the surviving mutants.
"""

from __future__ import annotations

import re
import sys
from collections import Counter, defaultdict

CODEC = re.compile(r"drivers\.can\.x(ǁJointRanges|ǁBusLoad|_float_to_uint|_uint_to_float|"
                   r"_encode_|_decode_|_frame_bits|_bus_loads|_check_bus_load|__dbc_signal|"
                   r"_dbc_text|_socketcand_ascii|ǁTorqueFrames)")
KILLED = {"killed", "timeout"}


def group(name: str) -> str:
    """The row a mutant counts in: ``uvmsd/control``, ``uvmsd/daemon/tick.py``..."""
    if name.startswith("drivers.can."):
        return "drivers/can.py (codec)" if CODEC.match(name) else "drivers/can.py (buses)"
    parts = name.split(".")
    module = "/".join(parts[:3]) + ".py"
    return "/".join(parts[:2]) if parts[1] in ("control", "model") else module


def main(argv: list[str]) -> int:
    counts: dict[str, Counter] = defaultdict(Counter)
    survivors = []
    for line in sys.stdin:
        name, sep, status = line.strip().rpartition(": ")
        if not sep or "__mutmut_" not in name:
            continue
        counts[group(name)][status] += 1
        if status == "survived":
            survivors.append(name)
    print("| module | killed | survived | no tests | not run | score |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for g in sorted(counts):
        c = counts[g]
        killed = sum(c[s] for s in KILLED)
        done = killed + c["survived"]
        score = f"{100 * killed / done:.1f} %" if done else "-"
        print(f"| {g} | {killed} | {c['survived']} | {c['no tests']} | {c['not checked']} "
              f"| {score} |")
    if "--survivors" in argv:
        print("\n".join(["", *sorted(survivors)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
