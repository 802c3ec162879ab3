"""``Viewer``: the arm in a browser (viser), with a draggable target solved live, branches, paths, collisions and a
calibration.

The page is built from the records of :mod:`torchik.viz.scene`, handed to viser by :mod:`torchik.viz.serve`; this
module wires the controls. viser is imported when a viewer starts, so ``import torchik.viz`` does not need it.
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import torch
from torch import Tensor

from torchik.collision import CollisionModel, Scene
from torchik.robots import Robot, robot_from_urdf_text
from torchik.viz import scene as nodes
from torchik.viz import serve
from torchik.viz.geometry import ArmGeometry, chain_frames, read_arm

__all__ = ["Viewer"]

_GHOST = (150, 150, 160)


class Viewer:
    """A web page (viser) showing ``robot``: its shapes, a target to drag, its joints, branches, paths and obstacles.

    * The arm from its URDF's visual meshes (collision meshes or capsules where a link has none; the files that could
      not be read are in ``missing_``).
    * A target frame to drag: each move is solved with ``solver.solve(T, near=current)``; the joints show as sliders
      (which move the arm too) and the position and rotation errors, ``converged`` and the clearance as text.
    * "Branches": every ``solve_all`` solution of the target as a ghost arm (green: free, red: in collision, grey:
      no collision model), with its clearance, and a button to jump to one.
    * "Path": targets recorded from the gizmo (or ``path``) solved with ``solve_path`` from the current joints and
      played back; the tool's path is drawn with the jumps marked.
    * Toggles for the scene's obstacles and the collision cover's spheres.
    * With a calibrated robot (:func:`torchik.calibration.load_calibration`): the nominal arm beside the calibrated
      one at the same joints, and each measured pose as a dot coloured by its error (nominal and calibrated).

    Args:
        robot: The robot, or a calibrated robot.
        solver: A fitted :class:`~torchik.ik.PoseIK` for ``robot`` (default: one fitted when the viewer starts).
        scene: Obstacles (:class:`~torchik.collision.Scene`).
        collision: A :class:`~torchik.collision.CollisionModel` for the cover and the clearance (default: the
            solver's).
        urdf: The URDF to read the shapes from (default: the robot's own).
        package_dirs: Folders for ``package://`` mesh paths.
        path: Target poses ``[N, 4, 4]`` of a path to play (more can be recorded on the page).
        theta: The joints at start ``[dof]`` (default: the middle of the limits, 0 where they hold it).
        host: The address to listen on (default: loopback only).
        port: The port (0: any free one).

    Attributes:
        theta_: The joints shown, ``[dof]`` float64 NumPy.
        branches_: The reached branches of the last :meth:`show_branches`, ``[K, dof]``.
        branch_clearance_: Their clearances ``[K]`` (m), or None without a collision model.
        path_: The last :meth:`solve_path`'s :class:`~torchik.ik.PathSolution`.
        target, sliders, status: viser's handles of the target gizmo, the joint sliders and the status text.
        frames_toggle, scene_toggle, cover_toggle: viser's checkboxes of the link frames, the scene, the cover.
        missing_: The mesh files that could not be read.
        url_: ``http://host:port`` once started.

    Example:
        >>> from torchik.robots import load_robot
        >>> viewer = Viewer(load_robot("ur5"), port=0)
        >>> viewer.host
        '127.0.0.1'
    """

    def __init__(self, robot: Robot, solver=None, scene: Scene | None = None, *, collision: CollisionModel | None = None,
                 urdf: str | os.PathLike | None = None, package_dirs=(), path: Tensor | None = None,
                 theta: Tensor | None = None, host: str = "127.0.0.1", port: int = 8080) -> None:
        from torchik.ik import PoseIK

        if not isinstance(robot, Robot):
            raise TypeError(f"Viewer: robot must be a torchik.robots.Robot, got {type(robot).__name__}")
        if solver is not None and not isinstance(solver, PoseIK):
            raise TypeError(f"Viewer: solver must be a torchik.ik.PoseIK, got {type(solver).__name__}")
        if scene is not None and not isinstance(scene, Scene):
            raise TypeError(f"Viewer: scene must be a torchik.collision.Scene, got {type(scene).__name__}")
        if collision is not None and not isinstance(collision, CollisionModel):
            raise TypeError(f"Viewer: collision must be a CollisionModel, got {type(collision).__name__}")
        if not isinstance(host, str) or not host:
            raise TypeError(f"Viewer: host must be a non-empty str, got {host!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"Viewer: port must be an int in [0, 65535], got {port!r}")
        if path is not None:
            path = torch.as_tensor(path, dtype=torch.float64)
            if path.ndim != 3 or path.shape[1:] != (4, 4) or len(path) == 0:
                raise ValueError(f"Viewer: path must have shape [N, 4, 4], N >= 1, got {tuple(path.shape)}")
        if theta is not None:
            theta = torch.as_tensor(theta, dtype=torch.float64)
            if theta.shape != (robot.dof,) or not bool(torch.isfinite(theta).all()):
                raise ValueError(f"Viewer: theta must be finite with shape [{robot.dof}], got {tuple(theta.shape)}")
        self.robot = robot
        self.solver = solver
        self.scene = scene
        self.collision = collision
        self.urdf = urdf
        self.package_dirs = package_dirs
        self.path = path
        self.theta = theta
        self.host = host
        self.port = port
        self._server = None

    # ------------------------------------------------------------------ life
    def start(self) -> "Viewer":
        """Read the arm, fit a solver if none was given, and serve the page; returns the viewer.

        Raises:
            ImportError: Without viser (``pip install 'torchik[viz]'``).
            OSError: If the port is busy (one line naming it).
        """
        from torchik.ik import PoseIK

        serve.check_viser()
        serve.check_port(self.host, self.port)  # before the solver's fit: a busy port fails at once

        robot = self.robot
        self.arm_: ArmGeometry = read_arm(robot, self.urdf, package_dirs=self.package_dirs, warn=False)
        self.missing_ = self.arm_.missing
        if self.solver is None:
            self.solver = PoseIK(robot, prototypes=256, seed=0).fit()
        self.model_ = self.collision if self.collision is not None else self.solver.collision
        lo, hi = robot.joint_limits[:, 0].double(), robot.joint_limits[:, 1].double()
        start = self.theta if self.theta is not None else ((lo + hi) / 2).where((lo > 0) | (hi < 0), 0.0)
        self.theta_ = start.detach().cpu().numpy().astype(np.float64)
        self.targets_: list[np.ndarray] = [] if self.path is None else [t for t in self.path.numpy()]
        self.branches_ = None
        self.path_ = None
        self._lock = threading.RLock()
        self._quiet = False
        self._playing = threading.Event()
        server = serve.start_server(self.host, self.port)
        self._server = server
        self.url_ = f"http://{self.host if ':' not in self.host else '[' + self.host + ']'}:{server.get_port()}"
        self._build()
        return self

    def stop(self) -> None:
        """Stop the server (no output)."""
        self._playing.clear()
        server, self._server = self._server, None
        if server is not None:
            serve.stop_server(server)

    def __enter__(self) -> "Viewer":
        return self if self._server is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Block until Ctrl-C (``KeyboardInterrupt``), then stop the server and re-raise."""
        try:
            while self._server is not None:
                time.sleep(0.2)
        finally:
            self.stop()

    @property
    def server(self):
        """The ``viser.ViserServer`` (None when stopped)."""
        return self._server

    # ------------------------------------------------------------------ page
    def _add(self, node: nodes.Node):
        return serve.add_node(self._server, node, axes_length=max(0.03, self.robot.reach / 20))

    def _build(self) -> None:
        server, robot = self._server, self.robot
        server.scene.set_up_direction("+z")
        reach = max(robot.reach, 0.2)
        side = 0.625 * reach if getattr(robot, "nominal_urdf", None) is not None else 0.0  # the nominal arm's offset
        server.initial_camera.position = (1.1 * reach, side - 1.2 * reach, 0.8 * reach)
        server.initial_camera.look_at = (0.0, side, 0.25 * reach)
        extent = 2 * max(1.0, robot.reach)
        server.scene.add_grid("/grid", width=extent, height=extent, cell_size=0.1, plane="xy")
        frames = chain_frames(robot, torch.as_tensor(self.theta_))
        self._frames = {}
        for node in nodes.arm_nodes(self.arm_, frames, "/arm"):
            handle = self._add(node)
            if node.kind == "frame":
                self._frames[node.name] = handle
        show = server.gui.add_folder("Show")
        with show:
            self.frames_toggle = server.gui.add_checkbox("Link frames", False)
            self.scene_toggle = server.gui.add_checkbox("Scene", self.scene is not None, disabled=self.scene is None)
            self.cover_toggle = server.gui.add_checkbox("Collision cover", False, disabled=self.model_ is None)
        self.frames_toggle.on_update(lambda _: self._set_frames_visible())
        if self.scene is not None:
            self._scene = [self._add(n) for n in nodes.scene_nodes(self.scene, extent=max(1.0, robot.reach))]
            self.scene_toggle.on_update(lambda _: [setattr(h, "visible", self.scene_toggle.value) for h in self._scene])
        if self.model_ is not None:
            self._cover = []
            for node in nodes.cover_nodes(self.model_, frames, "/cover"):
                handle = self._add(node)
                if node.kind == "frame":
                    self._frames[node.name] = handle
                    self._cover.append(handle)
            self.cover_toggle.on_update(lambda _: [setattr(h, "visible", self.cover_toggle.value) for h in self._cover])
        pose = frames[-1]
        self.target = server.scene.add_transform_controls(
            "/target", scale=max(0.15, robot.reach / 4), position=pose[:3, 3], wxyz=nodes.wxyz(pose[:3, :3]))
        self.target.on_update(self._on_target)
        self.status = server.gui.add_markdown("")
        with server.gui.add_folder("Joints"):
            self.sliders = []
            for i, name in enumerate(robot.joint_names):
                lo, hi = (float(v) for v in robot.joint_limits[i])
                slider = server.gui.add_slider(name, lo, hi, (hi - lo) / 1000, float(self.theta_[i]))
                slider.on_update(self._on_slider)
                self.sliders.append(slider)
        with server.gui.add_folder("Branches"):
            self.branch_button = server.gui.add_button("Show every branch")
            self.branch_pick = server.gui.add_slider("Branch", 0, 7, 1, 0, disabled=True)
            self.jump_button = server.gui.add_button("Jump to branch", disabled=True)
            self.branch_text = server.gui.add_markdown("")
        self.branch_button.on_click(lambda _: self.show_branches())
        self.jump_button.on_click(lambda _: self.jump_to_branch(int(self.branch_pick.value)))
        with server.gui.add_folder("Path"):
            self.record_button = server.gui.add_button("Record target")
            self.clear_button = server.gui.add_button("Clear")
            self.play_button = server.gui.add_button("Solve and play")
            self.path_text = server.gui.add_markdown(self._path_summary())
        self.record_button.on_click(lambda _: self.record_target())
        self.clear_button.on_click(lambda _: self.clear_path())
        self.play_button.on_click(lambda _: self.play_path())
        if getattr(robot, "nominal_urdf", None) is not None:
            self._build_calibration(frames)
        if self.missing_:
            server.gui.add_markdown(f"**{len(self.missing_)} mesh file(s) not read** (drawn from other geometry or as "
                                    "capsules):\n\n" + "\n".join(f"- `{m}`" for m in self.missing_))
        self._update_status(None)

    def _build_calibration(self, frames: np.ndarray) -> None:
        """The nominal arm beside the calibrated one, and each measured pose's error."""
        cal = self.robot
        nominal = robot_from_urdf_text(cal.nominal_urdf, cal.urdf_path, base_link=cal.base_link,
                                       end_link=cal.end_link, task_dim=cal.task_dim)
        self.nominal_ = nominal
        self._offset = np.array([0.0, 1.25 * cal.reach, 0.0])
        self._nominal_arm = read_arm(nominal, cal.nominal_urdf, package_dirs=self.package_dirs, warn=False)
        self._server.scene.add_frame("/nominal", show_axes=False, position=self._offset)
        for node in nodes.arm_nodes(self._nominal_arm, chain_frames(nominal, torch.as_tensor(self.theta_)),
                                    "/nominal/arm", colour=_GHOST):
            handle = self._add(node)
            if node.kind == "frame":
                self._frames[node.name] = handle
        self._server.scene.add_label("/nominal/label", "nominal", position=(0.0, 0.0, -0.05))
        self._server.scene.add_label("/arm_label", "calibrated", position=(0.0, 0.0, -0.05))
        report = cal.report
        lines = ["**Calibration**: position error per measured pose (mm)", "", "| | median | max |", "|---|---|---|"]
        if report is not None:
            for split in ("train", "holdout"):
                where = report.positions.get(split)
                if where is None or len(where) == 0 or f"{split}/calibrated" not in report.errors:
                    continue
                where = np.asarray(where, dtype=np.float64)
                calibrated = np.asarray(report.errors[f"{split}/calibrated"][0], dtype=np.float64)
                before = np.asarray(report.errors[f"{split}/nominal"][0], dtype=np.float64)
                top = float(np.nanmax(before)) if len(before) else None
                for n in nodes.error_nodes(where, calibrated, f"/calibration/{split}", scale=top):
                    self._add(n)
                for n in nodes.error_nodes(where, before, f"/nominal/errors_{split}", scale=top):
                    self._add(n)
                for label, e in (("nominal", before), ("calibrated", calibrated)):
                    lines.append(f"| {split} {label} | {1e3 * np.nanmedian(e):.3f} | {1e3 * np.nanmax(e):.3f} |")
        self.calibration_text = self._server.gui.add_markdown("\n".join(lines))

    # ------------------------------------------------------------------ state
    def _set_frames_visible(self) -> None:
        for name, handle in self._frames.items():
            if name.startswith("/arm/"):
                handle.show_axes = self.frames_toggle.value

    def set_theta(self, theta) -> None:
        """Show the arm at joints ``theta [dof]`` (the sliders follow; the target stays)."""
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if theta.shape != (self.robot.dof,) or not np.isfinite(theta).all():
            raise ValueError(f"Viewer.set_theta: theta must be finite with shape [{self.robot.dof}], "
                             f"got {theta.shape}")
        with self._lock:
            self.theta_ = theta.copy()
            t = torch.as_tensor(theta)
            frames = chain_frames(self.robot, t)
            updates = nodes.frame_updates("/arm", frames) + nodes.frame_updates("/cover", frames)
            if hasattr(self, "nominal_"):
                updates += nodes.frame_updates("/nominal/arm", chain_frames(self.nominal_, t))
            with self._server.atomic():
                for name, q, p in updates:
                    handle = self._frames.get(name)
                    if handle is not None:
                        handle.wxyz, handle.position = q, p
                self._quiet = True
                try:
                    for slider, value in zip(self.sliders, theta):
                        slider.value = float(min(max(value, slider.min), slider.max))
                finally:
                    self._quiet = False

    def _on_slider(self, _event) -> None:
        if self._quiet:
            return
        self.set_theta([s.value for s in self.sliders])
        self._update_status(None)

    def target_pose(self) -> np.ndarray:
        """The target gizmo's pose ``[4, 4]`` in the base frame."""
        from scipy.spatial.transform import Rotation

        w, x, y, z = (float(v) for v in self.target.wxyz)
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
        pose[:3, 3] = self.target.position
        return pose

    def move_target(self, pose) -> None:
        """Move the target to ``pose [4, 4]`` (through viser, as a drag does) and solve it."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(f"Viewer.move_target: pose must be a finite [4, 4], got shape {pose.shape}")
        self.target.position = pose[:3, 3]
        self.target.wxyz = nodes.wxyz(pose[:3, :3])
        self.solve_target()

    def _on_target(self, _event) -> None:
        self.solve_target()

    def solve_target(self):
        """Solve the target's pose near the joints shown, show the answer, and return the solution."""
        with self._lock:
            goal = torch.as_tensor(self.target_pose())
            near = torch.as_tensor(self.theta_)
            sol = self.solver.solve(goal, near=near, scene=self.scene) if self.solver.collision is not None else \
                self.solver.solve(goal, near=near)
            self.set_theta(sol.theta.detach().cpu().numpy())
            self._update_status(sol)
            return sol

    def _clearance(self, theta: np.ndarray) -> np.ndarray | None:
        if self.model_ is None:
            return None
        t = torch.as_tensor(theta, dtype=torch.float64)
        return self.model_.distance(t, self.scene).detach().cpu().numpy()

    def _update_status(self, sol) -> None:
        deg = np.degrees(self.theta_)
        lines = ["**Joints** (deg): " + ", ".join(f"{v:.1f}" for v in deg)]
        if sol is not None:
            lines.append(f"**Target**: position error {1e3 * float(sol.pos_err):.3f} mm, rotation error "
                         f"{math.degrees(float(sol.rot_err)):.3f} deg, converged **{bool(sol.converged)}**")
        clearance = self._clearance(self.theta_)
        if clearance is not None:
            lines.append(f"**Clearance**: {1e3 * float(clearance):.1f} mm"
                         + (" (in collision)" if float(clearance) <= 0 else ""))
        self.status.content = "\n\n".join(lines)

    # ------------------------------------------------------------------ branches
    def show_branches(self):
        """Solve every branch of the target (``solve_all``) and show each as a ghost arm; returns the solution."""
        with self._lock:
            goal = torch.as_tensor(self.target_pose())
            every = self.solver.solve_all(goal, scene=self.scene) if self.solver.collision is not None else \
                self.solver.solve_all(goal)
            theta = every.theta.detach().cpu().numpy()
            reached = np.isfinite(theta).all(-1)  # the empty slots are NaN; colliding solutions keep theirs
            clearance = None if every.clearance is None else every.clearance.detach().cpu().numpy()
            if clearance is None and self.model_ is not None and reached.any():
                clearance = np.full(len(theta), np.nan)
                clearance[reached] = self._clearance(theta[reached])
            self.hide_branches()
            self.branches_ = theta[reached]
            self.branch_clearance_ = None if clearance is None else clearance[reached]
            rows = ["| branch | clearance (mm) |", "|---|---|"]
            for j, k in enumerate(np.flatnonzero(reached)):
                c = None if clearance is None else float(clearance[k])
                colour = _GHOST if c is None else (nodes.FREE if c > 0 else nodes.HIT)
                for node in nodes.arm_nodes(self.arm_, chain_frames(self.robot, torch.as_tensor(theta[k])),
                                            f"/ghost{j}", colour=colour, opacity=0.3):
                    handle = self._add(node)
                    if node.kind == "frame":
                        self._ghosts.append(handle)
                rows.append(f"| {j} | {'-' if c is None else f'{1e3 * c:.1f}'} |")
            n = len(self.branches_)
            self.branch_text.content = f"{n} branch(es)\n\n" + "\n".join(rows) if n else "no branch reaches the target"
            self.branch_pick.max = max(n - 1, 1)
            self.branch_pick.disabled = self.jump_button.disabled = n == 0
            return every

    def hide_branches(self) -> None:
        """Remove the ghost arms (the branches stay available to :meth:`jump_to_branch`)."""
        for handle in getattr(self, "_ghosts", []):
            handle.remove()
        self._ghosts = []

    def jump_to_branch(self, index: int) -> None:
        """Show the arm at branch ``index`` of the last :meth:`show_branches`."""
        if self.branches_ is None or not 0 <= index < len(self.branches_):
            count = 0 if self.branches_ is None else len(self.branches_)
            raise ValueError(f"Viewer.jump_to_branch: index must lie in [0, {count}), got {index}")
        self.set_theta(self.branches_[index])
        self._update_status(None)

    # ------------------------------------------------------------------ path
    def _path_summary(self) -> str:
        text = f"{len(self.targets_)} target(s) recorded"
        if self.path_ is not None:
            jumps = int(self.path_.jump.sum())
            text += f"; solved: {jumps} jump(s)"
            if self.path_.collision is not None:
                text += f", {int(self.path_.collision.sum())} pose(s) without a free answer"
        return text

    def record_target(self) -> None:
        """Append the target's pose to the path."""
        self.targets_.append(self.target_pose())
        self.path_text.content = self._path_summary()

    def clear_path(self) -> None:
        """Forget the recorded targets and the solved path."""
        self._playing.clear()
        self.targets_ = []
        self.path_ = None
        for handle in getattr(self, "_path_handles", []):
            handle.remove()
        self._path_handles = []
        self.path_text.content = self._path_summary()

    def solve_path(self):
        """Solve the recorded targets with ``solve_path`` from the joints shown and draw the tool's path (jumps
        marked); returns the :class:`~torchik.ik.PathSolution`, or None without targets."""
        if not self.targets_:
            return None
        with self._lock:
            goal = torch.as_tensor(np.stack(self.targets_))
            q0 = torch.as_tensor(self.theta_)
            path = self.solver.solve_path(goal, q0, scene=self.scene) if self.solver.collision is not None else \
                self.solver.solve_path(goal, q0)
            self.path_ = path
            tool = self.robot.fk_pose(path.theta.detach().double())[:, :3, 3].cpu().numpy()
            for handle in getattr(self, "_path_handles", []):
                handle.remove()
            collision = None if path.collision is None else path.collision.cpu().numpy()
            self._path_handles = [self._add(n) for n in nodes.path_nodes(tool, path.jump.cpu().numpy(), collision)]
            self.path_text.content = self._path_summary()
            return path

    def play_path(self, delay: float = 0.05) -> None:
        """Solve the path and play it back in a background thread (``delay`` seconds a pose)."""
        path = self.solve_path()
        if path is None:
            return
        self._playing.set()

        def play():
            for q in path.theta.detach().cpu().numpy():
                if not self._playing.is_set() or self._server is None:
                    return
                self.set_theta(q)
                time.sleep(delay)
            self._playing.clear()

        threading.Thread(target=play, daemon=True).start()
