"""What the viewer asks of viser: a quiet server on one address only, and each :class:`~torchik.viz.scene.Node` handed
over as the scene object of its kind. viser is imported here, inside the functions."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import socket

import numpy as np

from torchik.viz.scene import Node

__all__ = ["add_node", "check_port", "check_viser", "start_server", "stop_server"]


def check_viser() -> None:
    """Raise ``ImportError`` with the install line when viser is missing."""
    if importlib.util.find_spec("viser") is None:
        raise ImportError("torchik.viz.Viewer needs viser: pip install 'torchik[viz]'")


def check_port(host: str, port: int) -> None:
    """Refuse a busy port before viser, which would silently move to the next free one (port 0: any free one).

    Raises:
        OSError: One line naming the address.
    """
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise OSError(f"Viewer: cannot listen on {host}:{port}: {err.strerror or err} "
                          "(is another viewer running? pass another port)") from None


def start_server(host: str, port: int):
    """A ``viser.ViserServer`` on ``host:port`` exactly, without viser's banner and without its public share link.

    Raises:
        OSError: If the port is busy.
    """
    import viser

    check_port(host, port)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner of its own
        server = viser.ViserServer(host=host, port=port, verbose=False)
    # No public share link: the page stays on the address it listens on.
    server.request_share_url = lambda *args, **kwargs: None
    server.gui.configure_theme(show_share_button=False)
    if port and server.get_port() != port:  # taken between the check and viser's bind
        stop_server(server)
        raise OSError(f"Viewer: cannot listen on {host}:{port}: the port is busy")
    return server


def stop_server(server) -> None:
    """Stop a server quietly (viser prints "Server stopped")."""
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def add_node(server, node: Node, *, axes_length: float = 0.05):
    """Add one :class:`~torchik.viz.scene.Node` to ``server``'s scene; returns viser's handle."""
    s = server.scene
    common = {"position": node.position, "wxyz": node.wxyz, "visible": node.visible}
    opacity = node.opacity if node.opacity < 1 else None
    if node.kind == "frame":
        return s.add_frame(node.name, show_axes=False, axes_length=axes_length, axes_radius=axes_length / 15, **common)
    if node.kind == "mesh":
        return s.add_mesh_simple(node.name, node.vertices.astype(np.float32), node.faces.astype(np.uint32),
                                 color=node.colour, opacity=opacity, side="double" if opacity else "front", **common)
    if node.kind == "sphere":
        return s.add_icosphere(node.name, radius=max(node.radius, 1e-4), color=node.colour, subdivisions=1,
                               opacity=opacity, **common)
    if node.kind == "box":
        return s.add_box(node.name, color=node.colour, dimensions=tuple(node.size), opacity=opacity, **common)
    if node.kind == "points":
        colours = node.colours if node.colours is not None else np.array(node.colour, dtype=np.uint8)
        return s.add_point_cloud(node.name, node.points.astype(np.float32), colours,
                                 point_size=max(2 * node.radius, 0.004), point_shape="circle", **common)
    if node.kind == "segments":
        return s.add_line_segments(node.name, node.points.astype(np.float32), node.colours, thickness=0.006,
                                   **common)
    raise ValueError(f"add_node: unknown node kind {node.kind!r} of {node.name!r}")
