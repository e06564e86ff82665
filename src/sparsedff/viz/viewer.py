"""``sparsedff view``: a live, interactive 3D view of a model's feature field in the browser
(`viser <https://viser.studio>`_, whose web client ships prebuilt in its wheel: no network).

The view shows, in the world frame (metres, z up):

* the source scene's cleaned cloud and, with a target scene, the target's beside it (each
  shifted along +x so that the clouds do not overlap: :func:`sparsedff.viz.render.side_by_side`,
  as in :func:`sparsedff.viz.html.field_html`);
* a colouring to choose in the panel: the scene's RGB, the joint PCA of the raw or of the
  refined features (:func:`sparsedff.viz.field.field_views`), or the similarity of each kept
  point's refined feature to the demo region's (:func:`~sparsedff.viz.colors.similarity_colors`,
  yellow = close; the pruned points grey);
* the points that feature-voting pruning removes, in red (a checkbox);
* the demo hand on the source (orange) and, with a ``transfer`` result, the transferred hand on
  the target (blue) and the final palm positions of the restarts (black dots): the hand
  model's visual meshes posed by our FK (:func:`sparsedff.viz.mesh_render.posed_hand_mesh`).

:func:`serve_view` computes all of it, then starts the server (a background thread) and returns
a :class:`Viewer`; :func:`serve_forever` blocks until interrupted and stops the server.
"""

from __future__ import annotations

import errno
import json
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sparsedff.errors import InputError
from sparsedff.viz.colors import DEMO_RGB, PRUNED_RGB, RESTART_RGB, RESULT_RGB, similarity_colors

#: The colourings of the panel's dropdown: key → label.
COLORINGS = {
    "rgb": "scene RGB",
    "raw": "raw features (PCA)",
    "refined": "refined features (PCA)",
    "similarity": "similarity to the demo region",
}
UNSCORED_RGB = (0.6, 0.6, 0.6)
POINT_SIZE_M = 0.004


def _uint8(colors: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """(N, 3) RGB in [0, 1] → (N, 3) uint8."""
    return (255 * np.clip(np.asarray(colors, dtype=np.float64), 0.0, 1.0)).round().astype(np.uint8)


@dataclass
class Viewer:
    """A running view (:func:`serve_view`).

    Attributes:
        server: the ``viser.ViserServer``.
        url: ``http://HOST:PORT``.
        clouds: scene node of each side's kept points (``source``, ``target``).
        pruned: scene node of each side's pruned points (sides without pruned points absent).
        colors: per side and colouring (:data:`COLORINGS`), (N, 3) uint8 for every point of the
            side's cleaned cloud.
        kept: per side, the (N,) pruning mask.
        coloring: the dropdown of the colouring (its ``value`` is a label of :data:`COLORINGS`).
        show_pruned: the checkbox of the red pruned points.
        show_hands: the checkbox of the hands and the restart ends.
        hands: scene node of each hand mesh (``demo``, ``result``).
        restarts: scene node of the restarts' end points, or ``None``.
        shifts: per side, the (3,) shift applied to the side's world coordinates, metres.
        client_dir: the temporary folder of the served web client (removed by :meth:`stop`).
    """

    server: Any
    url: str
    clouds: dict[str, Any] = field(default_factory=dict)
    pruned: dict[str, Any] = field(default_factory=dict)
    colors: dict[str, dict[str, npt.NDArray[np.uint8]]] = field(default_factory=dict)
    kept: dict[str, npt.NDArray[np.bool_]] = field(default_factory=dict)
    coloring: Any = None
    show_pruned: Any = None
    show_hands: Any = None
    hands: dict[str, Any] = field(default_factory=dict)
    restarts: Any = None
    shifts: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    client_dir: Path | None = None

    def recolor(self) -> None:
        """Paint every cloud in the dropdown's colouring (pruned points red if checked)."""
        mode = next(key for key, label in COLORINGS.items() if label == self.coloring.value)
        for name, node in self.clouds.items():
            kept, colors = self.kept[name], self.colors[name][mode]
            node.colors = colors[kept]
            if name in self.pruned:
                red = np.tile(_uint8(PRUNED_RGB), (int((~kept).sum()), 1))
                self.pruned[name].colors = red if self.show_pruned.value else colors[~kept]

    def stop(self) -> None:
        """Stop the server (idempotent)."""
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.client_dir is not None:
            shutil.rmtree(self.client_dir, ignore_errors=True)
            self.client_dir = None


def check_address(host: str, port: int) -> None:
    """Refuse a port outside 1..65535, a host that does not resolve to a local address, and a
    port in use, before any work is done.

    Raises:
        InputError: naming ``--port`` or ``--host``.
    """
    if not isinstance(port, int) or not 0 < port < 65536:
        raise InputError("--port", f"expected a port from 1 to 65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise InputError("--host", f"{host!r}: {exc.strerror or exc}") from None
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server's asyncio does
            try:
                probe.bind(address)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise InputError("--port", f"port {port} on {host} is in use") from None
                raise InputError("--host", f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _side_colors(views: Any, name: str) -> dict[str, npt.NDArray[np.uint8]]:
    """Every colouring of :data:`COLORINGS` for one side: (N, 3) uint8 per point of its cloud."""
    side = views.sides[name]
    similarity = np.tile(np.asarray(UNSCORED_RGB), (len(side.kept), 1))
    if side.kept.any():
        similarity[side.kept] = similarity_colors(side.refined[side.kept], views.reference)[0]
    return {"rgb": np.asarray(side.cloud.colors, dtype=np.uint8).copy(), "raw": _uint8(views.raw_colors[name]),
            "refined": _uint8(views.refined_colors[name]), "similarity": _uint8(similarity)}


def _result_overlay(result: Path, hand: Any) -> tuple[Any, npt.NDArray[np.float64] | None]:
    """The transferred pose of a ``transfer`` result (checked against ``hand``) and its (R, 3)
    restart end positions (world, metres; ``None`` without ``transfer --record``)."""
    from sparsedff.hand.pose import read_pose

    pose, _ = read_pose(result)
    pose, _ = pose.validate(hand, result)
    record = json.loads(Path(result).read_text(encoding="utf-8")).get("optimization") or {}
    ends = record.get("restart_positions")
    return pose, (np.asarray(ends, dtype=np.float64).reshape(-1, 3) if ends else None)


def _offline_client(build: Path, into: Path) -> Path:
    """A copy of viser's prebuilt client in ``into`` (files linked, not copied) whose page loads
    nothing from the network: the analytics script tag of its ``index.html`` removed."""
    import re

    for entry in build.iterdir():
        if entry.name != "index.html":
            (into / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    page = (build / "index.html").read_text(encoding="utf-8")
    page = re.sub(r"<script[^>]*\bsrc=[\"']?https?://[^>]*>\s*</script>", "", page)  # remote scripts
    page = re.sub(r"<script>[^<]*\bgtag\([^<]*</script>", "", page)  # and the analytics' set-up
    (into / "index.html").write_text(page, encoding="utf-8")
    return into


def _start_server(host: str, port: int, client_dir: Path) -> Any:
    """A ``viser.ViserServer`` on ``host:port`` that serves the client in ``client_dir`` and never
    reaches the network: it does not try to build the client (which would fetch node.js) and its
    share button opens no tunnel."""
    import viser
    import viser._client_autobuild as autobuild
    import viser.infra

    build = Path(autobuild.build_dir)
    if not (build / "index.html").is_file():
        raise InputError(build, "viser's prebuilt web client is missing (reinstall viser)")
    original_server, original_build = viser.infra.WebsockServer, autobuild.ensure_client_is_built

    class OfflineServer(original_server):  # the client with no analytics tag
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["http_server_root"] = _offline_client(build, client_dir)
            super().__init__(*args, **kwargs)

    viser.infra.WebsockServer, autobuild.ensure_client_is_built = OfflineServer, lambda: None
    try:
        server = viser.ViserServer(host=host, port=port, label="sparsedff", verbose=False)
    finally:
        viser.infra.WebsockServer, autobuild.ensure_client_is_built = original_server, original_build
    if server.get_port() != port:  # viser moves to the next free port; we were asked for this one
        server.stop()
        raise InputError("--port", f"port {port} on {host} is in use")
    from viser._messages import ShareUrlUpdated

    def no_share_url(verbose: bool = True) -> None:  # the panel's share button: no tunnel to viser's relay
        server._websock_server.queue_message(ShareUrlUpdated(None))

    # (hiding the button instead, configure_theme(show_share_button=False), breaks viser 0.2.23's client)
    server.request_share_url = no_share_url
    server.scene.set_up_direction("+z")
    return server


def _add_clouds(viewer: Viewer, views: Any) -> npt.NDArray[np.float64]:
    """Add each side's kept and pruned points; returns all (N, 3) shown points (shifted)."""
    shown = []
    for name, side in views.sides.items():
        points = (side.cloud.points + viewer.shifts[name]).astype(np.float32)
        kept = viewer.kept[name] = np.asarray(side.kept, dtype=bool)
        viewer.colors[name] = _side_colors(views, name)
        start = viewer.colors[name]["refined"]
        viewer.clouds[name] = viewer.server.scene.add_point_cloud(
            f"/{name}/cloud", points[kept], start[kept].copy(), point_size=POINT_SIZE_M, point_shape="rounded")
        if (~kept).any():
            viewer.pruned[name] = viewer.server.scene.add_point_cloud(
                f"/{name}/pruned", points[~kept], start[~kept].copy(), point_size=POINT_SIZE_M, point_shape="rounded")
        shown.append(points)
    return np.concatenate(shown)


def _add_hands(viewer: Viewer, model: Any, hand: Any, overlay: tuple[Any, Any] | None) -> None:
    """The demo hand on the source; with a result's ``overlay`` (:func:`_result_overlay`), the
    transferred hand and the restart ends on the target."""
    from sparsedff.viz.mesh_render import posed_hand_mesh

    v, f = posed_hand_mesh(hand, model.demo)
    viewer.hands["demo"] = viewer.server.scene.add_mesh_simple(
        "/source/demo_hand", (v + viewer.shifts["source"]).astype(np.float32), f.astype(np.uint32),
        color=tuple(int(255 * c) for c in DEMO_RGB), opacity=0.85, flat_shading=True, side="double")
    if overlay is None:
        return
    pose, ends = overlay
    shift = viewer.shifts["target"]
    v, f = posed_hand_mesh(hand, pose)
    viewer.hands["result"] = viewer.server.scene.add_mesh_simple(
        "/target/result_hand", (v + shift).astype(np.float32), f.astype(np.uint32),
        color=tuple(int(255 * c) for c in RESULT_RGB), opacity=0.85, flat_shading=True, side="double")
    if ends is not None and len(ends):
        viewer.restarts = viewer.server.scene.add_point_cloud(
            "/target/restart_ends", (ends + shift).astype(np.float32), np.tile(_uint8(RESTART_RGB), (len(ends), 1)),
            point_size=4 * POINT_SIZE_M, point_shape="circle")


def _add_gui(viewer: Viewer) -> None:
    """The panel: the colouring dropdown, the pruned and hand checkboxes, and a summary."""
    gui = viewer.server.gui
    with gui.add_folder("sparsedff"):
        viewer.coloring = gui.add_dropdown("colours", tuple(COLORINGS.values()), initial_value=COLORINGS["refined"])
        viewer.show_pruned = gui.add_checkbox("pruned points in red", initial_value=False)
        show_hands = viewer.show_hands = gui.add_checkbox("hands and restart ends", initial_value=True)
        counts = [f"{name}: {len(v)} points, {int((~v).sum())} pruned" for name, v in viewer.kept.items()]
        gui.add_markdown("  \n".join(counts))
    viewer.coloring.on_update(lambda _: viewer.recolor())
    viewer.show_pruned.on_update(lambda _: viewer.recolor())

    def toggle_hands(_: Any) -> None:
        for node in [*viewer.hands.values(), *([viewer.restarts] if viewer.restarts is not None else [])]:
            node.visible = show_hands.value

    show_hands.on_update(toggle_hands)


def _frame_camera(server: Any, points: npt.NDArray[np.float64]) -> None:
    """Point every new client's camera at the clouds (``points`` (N, 3), world): from the front
    (−y), 35° above, aimed a little right of their centre so that the panel (top right) hides
    less of them."""
    lo, hi = points.min(0), points.max(0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 0.1))
    centre = (lo + hi) / 2 + np.array([0.12 * extent, 0.0, 0.0])
    direction = np.array([0.0, -np.cos(np.radians(35)), np.sin(np.radians(35))])
    position = centre + 0.95 * extent * direction

    @server.on_client_connect
    def _(client: Any) -> None:
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(position)
            client.camera.look_at = tuple(centre)


def serve_view(model: Any, source: Any, target: Any = None, result: Path | None = None, hand: str | Path | None = None,
               host: str = "127.0.0.1", port: int = 8080) -> Viewer:
    """Compute the view of the module docstring and serve it on ``http://host:port``.

    Args:
        model: a :class:`~sparsedff.model.FieldModel`.
        source, target: the model's source :class:`~sparsedff.scene.types.Scene` and an optional
            target scene.
        result: an optional ``transfer`` result JSON (on ``target``): its hand and restart ends.
        hand: the hand (a built-in name or a description file; default the model's).
        host, port: where to listen.

    Returns:
        The running :class:`Viewer` (the server runs in background threads; :meth:`Viewer.stop`).

    Raises:
        InputError: for a bad or busy ``--port``/``--host``, a result without a target scene, or
            a result whose pose does not fit the hand.
    """
    from sparsedff.hand.hands import recorded_hand
    from sparsedff.viz.field import field_views
    from sparsedff.viz.render import side_by_side

    check_address(host, port)
    hand_model = recorded_hand(model.info, hand)
    overlay = _result_overlay(Path(result), hand_model) if result is not None else None
    if overlay is not None and target is None:
        raise InputError("--result", "a result needs its target scene (give it with --scene)")
    views = field_views(model, source, target)
    client_dir = Path(tempfile.mkdtemp(prefix="sparsedff-view-"))
    viewer = Viewer(server=None, url=f"http://{host}:{port}", client_dir=client_dir)
    try:  # from here on, a failure stops the server and removes the client folder
        viewer.server = _start_server(host, port, client_dir)
        viewer.shifts = side_by_side({name: side.cloud.points for name, side in views.sides.items()})
        points = _add_clouds(viewer, views)
        _add_hands(viewer, model, hand_model, overlay)
        _add_gui(viewer)
        _frame_camera(viewer.server, points)
    except BaseException:
        viewer.stop()
        raise
    return viewer


def serve_forever(viewer: Viewer, poll_s: float = 0.2) -> None:
    """Block until interrupted (Ctrl-C, SIGTERM: whatever the signal handler raises), then stop
    the server."""
    try:
        while True:
            time.sleep(poll_s)
    finally:
        viewer.stop()
