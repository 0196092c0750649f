"""Reads a .tlog with pymavlink (the reader MAVProxy and mavlogdump.py use) and prints, as
JSON, how many messages of each type it found, how many records it could not parse, and
the systems that sent them (messages outside its dialect, such as ESC_STATUS in older
pymavlink releases, come as UNKNOWN_<id>, whole frames without a parsed header).

usage: read_tlog.py FILE
"""
import json
import os
import sys

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

log = mavutil.mavlink_connection(sys.argv[1], dialect="common")
counts, bad, systems = {}, 0, set()
while True:
    m = log.recv_match()
    if m is None:
        break
    t = m.get_type()
    if t == "BAD_DATA":
        bad += 1
        continue
    counts[t] = counts.get(t, 0) + 1
    if not t.startswith("UNKNOWN_"):
        systems.add(m.get_srcSystem())
print(json.dumps({"counts": counts, "bad": bad, "systems": sorted(systems), "total": sum(counts.values())}))
