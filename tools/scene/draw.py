"""The fleet as a Foxglove 3D scene (``foxglove.SceneUpdate``), drawn from a FleetModel.

Pure: the same function draws the live bridge's scene (``fleet foxglove``) and the one the
recorder writes next to the poses. Entities (frame ``world``, z up, metres):

- ``vehicle/<i>``: a flat box at the vehicle's pose (attitude included) coloured by its mode,
  an arrow along its heading, its id as a label;
- ``target/<i>``: a translucent sphere at its formation target r + delta_i;
- ``links``: a line j -> i for every edge of the topology in force, green when i used fresh
  data from j, shading to orange with the data's age or the link's recent loss, red when i
  used nothing from j (lost or stale);
- ``reference``: the leader's reference path ahead (one period of a circle or figure eight,
  20 s otherwise) and the point r(t);
- ``info``: the formation, its error (RMS about the centroid) and sim time, as text.

``fleet_metrics`` gives the same figures as data (FleetMetrics on fleet/foxglove/metrics)
for a plot of the formation error and a table of the links.
"""

from __future__ import annotations

import math

from foxglove import messages as fm

from fleetform.bus import keys
from fleetform.bus.messages import (
    DecodeError,
    FleetMetrics,
    LinkMetrics,
    Liveliness,
    SimStatus,
    State,
    config_kind_of_key,
    decode,
    describe_version,
    message_type,
)
from fleetform.control.reference import ReferenceError, evaluate
from fleetform.tools.dash.model import STALE_AGE, FleetModel

MODE_RGB = {"flying": (0.2, 0.8, 0.3), "takeoff": (0.2, 0.8, 0.3), "holding": (0.95, 0.8, 0.1),
            "fallback": (1.0, 0.55, 0.0), "landed": (0.3, 0.5, 1.0), "waiting": (0.3, 0.5, 1.0),
            "lost": (0.9, 0.1, 0.1), "silent": (0.8, 0.2, 0.8)}
PATH_POINTS = 120
PATH_AHEAD = 20.0  # s of a reference path without a period


def quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the Z-Y-X Euler angles (roll, pitch, yaw), rad."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _pose(x: float, y: float, z: float, q: tuple[float, float, float, float] = (0, 0, 0, 1)
          ) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z),
                   orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _stamp(ns: int) -> fm.Timestamp:
    sec, nsec = divmod(max(int(ns), 0), 10**9)
    return fm.Timestamp(sec, nsec)


def link_rgb(age: float | None, loss: float) -> tuple[float, float, float]:
    """Green (fresh, nothing lost) -> orange (old, or lossy) -> red (nothing used)."""
    if age is None:
        return (0.9, 0.1, 0.1)
    bad = min(max(age / (5 * STALE_AGE), 0.0 if math.isnan(loss) else min(loss * 2, 1.0)), 1.0)
    return (0.2 + 0.8 * bad, 0.8 - 0.3 * bad, 0.3 - 0.3 * bad)


def reference_path(model: FleetModel, t: float) -> list[tuple[float, float]]:
    """r over the path ahead of sim time ``t`` (empty without a reference)."""
    ref = model.active("reference", t)
    if ref is None:
        return []
    ahead = float(ref.params.get("period", PATH_AHEAD)) if ref.kind in ("circle", "figure8") \
        else PATH_AHEAD
    pts = []
    for k in range(PATH_POINTS + 1):
        try:
            (x, y), _, _ = evaluate(ref.kind, ref.params, t + ahead * k / PATH_POINTS)
        except ReferenceError:
            return []
        pts.append((float(x), float(y)))
    return pts


def formation_rms(model: FleetModel) -> float:
    errs = [e for i in model.agents if not math.isnan(e := model.formation_error(i))]
    return math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else float("nan")


def fleet_metrics(model: FleetModel) -> FleetMetrics:
    """The formation error (whole and per agent) and every link of the topology in force."""
    t = model.sim_time()
    form = model.active("formation", t)
    topo = model.active("topology", t)
    per = {i: e * 100 for i in sorted(model.agents)
           if not math.isnan(e := model.formation_error(i))}
    rms = formation_rms(model)
    links = []
    for j, i in sorted(topo.edges, key=lambda e: (e[1], e[0])) if topo is not None else []:
        age, loss = model.link(j, i)
        links.append(LinkMetrics(link=f"{j}->{i}", src=j, dst=i, used=age is not None,
                                 age_ms=None if age is None else round(age * 1e3, 3),
                                 loss=None if math.isnan(loss) else round(loss, 4)))
    return FleetMetrics(t=t, formation=form.name if form is not None else "",
                        formation_error_cm=None if math.isnan(rms) else rms * 100,
                        agent_error_cm=per, links=links)


def scene_update(model: FleetModel, now: float, stamp_ns: int) -> fm.SceneUpdate:
    """The whole scene as the model knows it at wall time ``now`` (for lost agents);
    entities stamped ``stamp_ns``."""
    ts = _stamp(stamp_ns)
    t = model.sim_time()
    form = model.active("formation", t)
    topo = model.active("topology", t)
    alt = form.altitude if form is not None else 1.0
    entities: list[fm.SceneEntity] = []
    pos: dict[int, tuple[float, float, float]] = {}
    for i, a in sorted(model.agents.items()):
        st = a.state
        if st is None:
            continue
        pos[i] = st.pos
        x, y, z = st.pos
        ph, th, ps = st.att
        mode = a.mode(now)
        rgb = MODE_RGB.get(mode, MODE_RGB["flying"])
        entities.append(fm.SceneEntity(
            timestamp=ts, frame_id="world", id=f"vehicle/{i}",
            metadata=[fm.KeyValuePair(key="mode", value=mode)],
            cubes=[fm.CubePrimitive(pose=_pose(x, y, z, quaternion(ph, th, ps)),
                                    size=fm.Vector3(x=0.35, y=0.35, z=0.06),
                                    color=_color(rgb))],
            arrows=[fm.ArrowPrimitive(pose=_pose(x, y, z + 0.04, quaternion(0.0, 0.0, ps)),
                                      shaft_length=0.25, shaft_diameter=0.03,
                                      head_length=0.1, head_diameter=0.08,
                                      color=_color((0.95, 0.95, 0.95)))],
            texts=[fm.TextPrimitive(pose=_pose(x, y, z + 0.25), billboard=True, font_size=16.0,
                                    scale_invariant=True, color=_color((1.0, 1.0, 1.0)),
                                    text=str(i))]))
        if form is not None and i in form.offsets:
            tx, ty = st.target
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id="world", id=f"target/{i}",
                spheres=[fm.SpherePrimitive(pose=_pose(tx, ty, alt),
                                            size=fm.Vector3(x=0.15, y=0.15, z=0.15),
                                            color=_color(rgb, 0.35))]))
    lines = []
    if topo is not None:
        for j, i in topo.edges:
            if i in pos and j in pos:
                age, loss = model.link(j, i)
                lines.append(fm.LinePrimitive(
                    type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(0.0, 0.0, 0.0),
                    thickness=0.025, points=[fm.Point3(x=pos[j][0], y=pos[j][1], z=pos[j][2]),
                                             fm.Point3(x=pos[i][0], y=pos[i][1], z=pos[i][2])],
                    color=_color(link_rgb(age, loss), 0.9)))
    entities.append(fm.SceneEntity(timestamp=ts, frame_id="world", id="links", lines=lines))
    path = reference_path(model, t)
    ref_ent = fm.SceneEntity(timestamp=ts, frame_id="world", id="reference")
    if path:
        x0, y0 = path[0]
        ref_ent = fm.SceneEntity(
            timestamp=ts, frame_id="world", id="reference",
            lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                    pose=_pose(0.0, 0.0, 0.0), thickness=0.015,
                                    points=[fm.Point3(x=x, y=y, z=alt) for x, y in path],
                                    color=_color((0.6, 0.7, 1.0), 0.8))],
            spheres=[fm.SpherePrimitive(pose=_pose(x0, y0, alt),
                                        size=fm.Vector3(x=0.1, y=0.1, z=0.1),
                                        color=_color((0.6, 0.7, 1.0)))])
    entities.append(ref_ent)
    rms = formation_rms(model)
    cx = sum(p[0] for p in pos.values()) / len(pos) if pos else 0.0
    cy = sum(p[1] for p in pos.values()) / len(pos) if pos else 0.0
    name = f"{form.name} v{describe_version(form.version)}" if form is not None else \
        "no formation"
    err = "-" if math.isnan(rms) else f"{rms * 100:.2f} cm"
    entities.append(fm.SceneEntity(
        timestamp=ts, frame_id="world", id="info",
        texts=[fm.TextPrimitive(pose=_pose(cx, cy, alt + 1.0), billboard=True, font_size=18.0,
                                scale_invariant=True, color=_color((1.0, 1.0, 1.0)),
                                text=f"{name}  error {err}  t = {t:.1f} s")]))
    return fm.SceneUpdate(entities=entities)


class SceneFromMessages:
    """The scene of a stream of fleet messages as they are recorded (key, payload, wall time):
    the agents' views, configuration, sim status and liveliness feed a FleetModel, and each
    time a new round of views begins (every 10 ticks) the scene of the round before is due.
    The recorder writes it next to the poses; pure, no I/O."""

    def __init__(self) -> None:
        self.model = FleetModel("", "recording")
        self._round = -1  # tick of the last round of views drawn
        self.failures = 0
        self.last_failure = ""

    def take(self, key: str, data: bytes, now: float
             ) -> tuple[fm.SceneUpdate, FleetMetrics] | None:
        """The scene and metrics now due (of the round of views before this one), if any."""
        kind = message_type(key)
        if kind is None:
            return None
        m = self.model
        try:
            if key.endswith("/view"):
                st = decode(data, State)
                if st.tick < 0 or st.id < 0 or not keys.is_own_state_key(key, st.id):
                    return None  # no agent sends that
                due = self._round >= 0 and st.tick > self._round and bool(m.agents)
                scene = self._draw(now) if due else None
                m.on_state(st, now)
                self._round = max(self._round, st.tick)
                return scene
            if kind is SimStatus:
                m.on_status(decode(data, SimStatus), now)
            elif kind is Liveliness:
                ev = decode(data, Liveliness)
                i = keys.id_of(ev.key)
                if i is not None and "/agent/" in ev.key:
                    m.on_alive(i, ev.alive, now)
            elif (ck := config_kind_of_key(key)) is not None:
                m.on_config(decode(data, ck.type), now)
        except DecodeError:
            pass  # a foreign or hostile payload: recorded as it came, not drawn
        return None

    def _draw(self, now: float) -> tuple[fm.SceneUpdate, FleetMetrics] | None:
        try:
            return scene_update(self.model, now, int(now * 1e9)), fleet_metrics(self.model)
        except (ValueError, ArithmeticError, KeyError) as exc:
            # a drawing must never cost the recording: skip this frame, count it
            self.failures += 1
            self.last_failure = f"{type(exc).__name__}: {exc}"
            return None
