"""The SUMO input files the bridge runs on: the paper's straight highway built with SUMO's own
netconvert, and a route file placing the platoons.

The highway (paper §4: 1500 m, two-way, four lanes, i.e. two per direction) is two nodes and one edge
per direction, `forward` (west -> east, +x) and `backward` (east -> west); netconvert lays the lanes
out right-hand-drive, 3.2 m wide. Vehicles are inserted at time 0 exactly where the scenario puts
them (`insertionChecks="none"`: SUMO would otherwise refuse a 10 m gap at 10 m/s as unsafe for its
own car-following model, which the bridge switches off anyway).
"""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

FORWARD_EDGE = "forward"
BACKWARD_EDGE = "backward"


class SumoToolError(RuntimeError):
    """A SUMO tool that is missing or failed, with its own message."""


def sumo_binary(name: str) -> str:
    """Path of a SUMO program (sumo, sumo-gui, netconvert): on PATH, next to this Python (the
    eclipse-sumo wheel installs them into the venv's bin), or under SUMO_HOME."""
    found = shutil.which(name)
    if found:
        return found
    import sys

    candidates = [Path(sys.executable).parent / name]
    try:
        import sumo  # the eclipse-sumo wheel

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    for path in candidates:
        if path.exists():
            return str(path)
    raise SumoToolError(f"{name}: not found on PATH, in {Path(sys.executable).parent} or SUMO_HOME "
                        "(pip install eclipse-sumo provides it)")


def build_highway(out_dir: Path, length_m: float, lanes_per_direction: int, two_way: bool = True,
                  speed_limit_mps: float = 40.0) -> Path:
    """`highway.net.xml` in out_dir: a straight road of the given length, built by netconvert."""
    out_dir.mkdir(parents=True, exist_ok=True)
    nodes = out_dir / "highway.nod.xml"
    edges = out_dir / "highway.edg.xml"
    net = out_dir / "highway.net.xml"
    nodes.write_text(f'<nodes>\n  <node id="west" x="0" y="0"/>\n  <node id="east" x="{length_m:.3f}" y="0"/>\n</nodes>\n')
    lines = [f'  <edge id="{FORWARD_EDGE}" from="west" to="east" numLanes="{lanes_per_direction}" speed="{speed_limit_mps}"/>']
    if two_way:
        lines.append(f'  <edge id="{BACKWARD_EDGE}" from="east" to="west" numLanes="{lanes_per_direction}" speed="{speed_limit_mps}"/>')
    edges.write_text("<edges>\n" + "\n".join(lines) + "\n</edges>\n")
    result = subprocess.run([sumo_binary("netconvert"), "--node-files", str(nodes), "--edge-files", str(edges),
                             "--no-turnarounds", "true", "--output-file", str(net)],
                            capture_output=True, text=True)
    if result.returncode != 0 or not net.exists():
        raise SumoToolError(f"netconvert failed: {result.stderr.strip() or result.stdout.strip()}")
    return net


@dataclass(frozen=True)
class Placement:
    """Where and when one vehicle enters: its route, front-bumper position along the first edge (m),
    lane index, speed, and its departure (ms; 0: at the start, SUMO's first step)."""

    vehicle: int
    edges: tuple[str, ...]
    depart_pos_m: float
    lane: int
    speed_mps: float
    depart_ms: int = 0


def sumo_id(vehicle: int) -> str:
    return f"v{vehicle}"


def write_routes(path: Path, placements: list[Placement], vehicle_length_m: float) -> Path:
    """A route file with one vType (the paper's 5 m car, minGap 0 so SUMO's gaps are bumper to
    bumper) and every placed vehicle departing at its depart_ms (in SUMO's seconds, exact at the 1 ms step).
    Vehicles are written in departure order: SUMO wants a route file sorted by depart time."""
    routes: dict[tuple[str, ...], str] = {}
    for p in placements:
        routes.setdefault(p.edges, f"route{len(routes)}")
    lines = ['<routes>',
             f'  <vType id="platoon_car" length="{vehicle_length_m}" minGap="0" accel="10" decel="10" '
             'emergencyDecel="20" sigma="0" speedDev="0"/>']
    lines += [f'  <route id="{name}" edges={quoteattr(" ".join(edges))}/>' for edges, name in routes.items()]
    for p in sorted(placements, key=lambda p: p.depart_ms):  # stable: equal departures keep their order
        depart = "0" if not p.depart_ms else f"{p.depart_ms / 1000:.3f}"
        lines.append(f'  <vehicle id="{sumo_id(p.vehicle)}" type="platoon_car" route="{routes[p.edges]}" depart="{depart}" '
                     f'departPos="{p.depart_pos_m:.6f}" departLane="{p.lane}" departSpeed="{p.speed_mps:.6f}" '
                     'insertionChecks="none"/>')
    lines.append('</routes>')
    path.write_text("\n".join(lines) + "\n")
    return path
