"""The road of the SUMO co-simulation: safin's own straight road or the user's network.

safin writes a straight two-lane edge itself (:func:`write_network`, plain XML turned
into a ``.net.xml`` by the packaged ``netconvert``). A user's own network
(``--net``) or SUMO configuration (``--sumocfg``) is used as it is instead: the
episode runs on one of its edges with at least two lanes (:func:`network_edge`;
``--edge`` picks it, by default the longest one), lane 0 the ego's original lane
and lane 1 the target lane, measured along the lane (SUMO's lane position), so the
edge may curve. Its lanes must be equally wide: that width is the w_l of the run.
"""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from safin.config import Physics

if TYPE_CHECKING:
    from safin.integrations.sumo_config import TrafficConfig

__all__ = [
    "EDGE_ID",
    "EGO_VCLASS",
    "NetworkEdge",
    "network_edge",
    "network_xml",
    "read_sumocfg",
    "write_network",
]

EDGE_ID = "road"
"""SUMO id of the single edge of safin's own road."""
EGO_VCLASS = "custom1"
"""SUMO vehicle class of the ego: the only class allowed to change from the target
lane back to the original lane when ``TrafficConfig.keep_target_lane`` is set."""


class NetworkError(ValueError):
    """A user network or configuration the co-simulation cannot use."""


def network_xml(phys: Physics, traffic: TrafficConfig) -> tuple[str, str]:
    """The ``.nod.xml`` and ``.edg.xml`` texts of the straight two-lane road.

    The edge runs along +x from (0, 0); ``spreadType="center"`` puts the lane centres at
    y = ∓w_l/2, so lane 0 (original) is the right lane and lane 1 (target) the left.
    """
    nodes = (
        "<nodes>\n"
        '  <node id="A" x="0.0" y="0.0"/>\n'
        f'  <node id="B" x="{traffic.road_length!r}" y="0.0"/>\n'
        "</nodes>\n"
    )
    change = f' changeRight="{EGO_VCLASS}"' if traffic.keep_target_lane else ""
    edges = (
        "<edges>\n"
        f'  <edge id="{EDGE_ID}" from="A" to="B" numLanes="2" '
        f'speed="{traffic.speed_limit!r}" spreadType="center">\n'
        f'    <lane index="0" width="{phys.w_l!r}"/>\n'
        f'    <lane index="1" width="{phys.w_l!r}"{change}/>\n'
        "  </edge>\n"
        "</edges>\n"
    )
    return nodes, edges


def write_network(directory: Path, phys: Physics, traffic: TrafficConfig) -> Path:
    """Write the road's plain XML and build ``road.net.xml`` with ``netconvert``.

    Returns:
        Path of the network file.

    Raises:
        SumoError: netconvert is missing or failed (its output is in the message).
    """
    from safin.integrations.sumo_connection import SumoError, _sumo_env, sumo_binary

    directory.mkdir(parents=True, exist_ok=True)
    nodes, edges = network_xml(phys, traffic)
    nod, edg = directory / "road.nod.xml", directory / "road.edg.xml"
    net = directory / "road.net.xml"
    nod.write_text(nodes, encoding="utf-8")
    edg.write_text(edges, encoding="utf-8")
    cmd = [
        str(sumo_binary("netconvert")),
        "--node-files",
        str(nod),
        "--edge-files",
        str(edg),
        "--output-file",
        str(net),
        "--no-turnarounds",
        "--no-warnings",
    ]
    res = subprocess.run(
        cmd, capture_output=True, text=True, env=_sumo_env(), timeout=60, check=False
    )
    if res.returncode != 0 or not net.is_file():
        raise SumoError(f"netconvert failed: {(res.stderr or res.stdout).strip()}")
    return net


@dataclass(frozen=True, slots=True)
class NetworkEdge:
    """The edge of a user network an episode runs on.

    Attributes:
        net: The ``.net.xml`` file.
        edge: Edge id.
        length: Length of its lane 0 [m].
        lane_width: Width of its lanes 0 and 1 [m] (the run's w_l).
        speed_limit: Speed limit of lane 0 [m/s].
    """

    net: Path
    edge: str
    length: float
    lane_width: float
    speed_limit: float


def read_sumocfg(path: Path) -> tuple[Path, list[Path]]:
    """The network file and the route files a ``.sumocfg`` names (paths resolved).

    Raises:
        NetworkError: Unreadable file or no ``net-file``.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise NetworkError(f"--sumocfg: cannot read {path}: {e}") from None
    base = path.parent

    def value(tag: str) -> str | None:
        el = root.find(f".//{tag}")
        return None if el is None else el.get("value")

    net = value("net-file")
    if not net:
        raise NetworkError(f"--sumocfg: {path} names no net-file")
    routes = [
        base / r.strip() for r in (value("route-files") or "").split(",") if r.strip()
    ]
    return base / net, routes


def network_edge(net: Path, edge: str | None = None) -> NetworkEdge:
    """The edge of ``net`` to drive on: ``edge``, or the longest with >= 2 lanes.

    Raises:
        NetworkError: Unreadable network, unknown edge, fewer than two lanes, or
            lanes 0 and 1 of different widths.
    """
    import sumolib

    if not net.is_file():
        raise NetworkError(f"--net: {net} does not exist")
    try:
        n = sumolib.net.readNet(str(net), withInternal=False)
    except Exception as e:  # noqa: BLE001  (sumolib raises XML / value errors)
        raise NetworkError(f"--net: cannot read {net}: {e}") from None
    if edge is not None:
        if not n.hasEdge(edge):
            raise NetworkError(f"--edge: {net.name} has no edge {edge!r}")
        ed = n.getEdge(edge)
        if ed.getLaneNumber() < 2:
            raise NetworkError(f"--edge: edge {edge!r} has fewer than two lanes")
    else:
        cands = [x for x in n.getEdges() if x.getLaneNumber() >= 2]
        if not cands:
            raise NetworkError(f"--net: {net.name} has no edge with two lanes or more")
        ed = max(cands, key=lambda x: x.getLanes()[0].getLength())
    l0, l1 = ed.getLanes()[0], ed.getLanes()[1]
    if abs(l0.getWidth() - l1.getWidth()) > 1e-6:
        raise NetworkError(
            f"--edge: lanes 0 and 1 of {ed.getID()!r} differ in width "
            f"({l0.getWidth():g} and {l1.getWidth():g} m)"
        )
    return NetworkEdge(
        net=net,
        edge=str(ed.getID()),
        length=float(l0.getLength()),
        lane_width=float(l0.getWidth()),
        speed_limit=float(l0.getSpeed()),
    )
