"""Animations of closed loops: the system drawn to scale moving along its path.

:func:`animate` writes a GIF (Matplotlib's ``PillowWriter``) or an MP4 (``FFMpegWriter``
with the ffmpeg binary of the ``imageio-ffmpeg`` package, extra ``mpfc[animate]``) of one
closed loop, or of several side by side (path following next to tracking), one frame per
``stride`` sampling instants. Each panel shows, in the plane of the path's first two
compared components:

- the path (thick grey) and the trajectory so far (black);
- the system at its measured state, drawn to scale from the model's parameters
  (``Model.params``, recorded in ``result.meta["model_params"]``): the unicycle robot's body
  and wheels (the model has no size: a nominal body, its radius 3 % of the scene), the car's outline
  with its wheelbase and steered front wheels, the two-link arm's links and joints, the X-Y
  table's tool with its two axes, a point mass for other models;
- the prediction at that step (the N+1 predicted outputs, dashed blue), the path point
  r(theta(t_k)) of the step (red diamond), and the time.

An arm made by :func:`mpfc.models.from_urdf` is drawn in 3-D instead: its links (the origins of
the chain's link frames from the base to the tool, by the URDF's forward kinematics), the tool
path, the trajectory, the prediction and the point r(theta).

The axes are named by the model's outputs (``result.meta["output_names"]``, see
:func:`mpfc.problem.model.output_names`): ``px``, ``py`` for the X-Y table, ``y1``, ``y2`` for an
output that is no state.

Everything it draws comes from the :class:`~mpfc.SimulationResult` (its ``prediction``,
``path_samples`` and ``meta``), so a run saved with :meth:`~mpfc.SimulationResult.save`
is animated from its file alone: ``mpfc animate RUN.npz [RUN2.npz] --out run.gif``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from mpfc.errors import ConfigurationError
from mpfc.paths.corridor import Corridor
from mpfc.sim.result import SimulationResult

__all__ = ["AnimationFile", "animate", "frame_count"]

_KIND_LABEL = {"tracking": "tracking", "path_following": "path following"}
_PANEL_INCHES = (5.0, 4.0)


@dataclass(frozen=True)
class AnimationFile:
    """What :func:`animate` wrote.

    Attributes
    ----------
    path
        The file (``.gif`` or ``.mp4``).
    frames
        Number of frames.
    width, height
        Frame size in pixels.
    fps
        Frames per second.
    """

    path: FilePath
    frames: int
    width: int
    height: int
    fps: float


def frame_count(results: SimulationResult | Sequence[SimulationResult], stride: int = 1) -> int:
    """Frames :func:`animate` makes: ceil(K / stride) for the longest run's K steps."""
    runs = _as_runs(results)
    stride = _stride(stride)
    return -(-max(r.steps for r in runs) // stride)


def animate(
    results: SimulationResult | Sequence[SimulationResult],
    out: str | FilePath,
    *,
    stride: int = 1,
    fps: float | None = None,
    dpi: int = 80,
    titles: Sequence[str] | None = None,
    corridor: Corridor | None = None,
) -> AnimationFile:
    """Write an animation of one closed loop, or of several side by side.

    Parameters
    ----------
    results
        One :class:`~mpfc.SimulationResult` or a sequence of them (e.g. path following and
        tracking of one problem); they are drawn in panels from left to right, at the same
        sampling instants (a shorter run holds its last frame). Each must carry its
        prediction and path samples (results made by :func:`mpfc.simulate` do).
    out
        The file to write: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg from ``imageio-ffmpeg``).
    stride
        Draw every ``stride``-th sampling instant (>= 1).
    fps
        Frames per second; default real time, ``1 / (stride * dt)``, capped at 30.
    dpi
        Pixels per inch; a panel is 5 x 4 inches (400 x 320 pixels at the default 80).
    titles
        One title per panel (default: the run's kind and model).
    corridor
        A :class:`~mpfc.Corridor` whose edges (the path shifted by its widths along the left
        normal of the panel's plane) are drawn in every panel; ``None``: none.

    Returns
    -------
    AnimationFile
        The path, the number of frames and the frame size.

    Raises
    ------
    ConfigurationError
        If a result has no steps or no recorded prediction, the runs have different sampling
        times, ``out`` has another suffix, ``stride``/``fps``/``dpi``/``titles`` are invalid,
        or ``.mp4`` is asked for without ``imageio-ffmpeg`` installed.
    """
    runs = _as_runs(results)
    stride = _stride(stride)
    target = FilePath(out)
    suffix = target.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ConfigurationError(f"out: expected a file name ending in .gif or .mp4, got {str(out)!r}")
    if isinstance(dpi, bool) or not isinstance(dpi, (int, np.integer)) or not 10 <= dpi <= 600:
        raise ConfigurationError(f"dpi: expected an integer in 10..600, got {dpi!r}")
    dts = {round(r.dt, 12) for r in runs}
    if len(dts) != 1:
        raise ConfigurationError(f"results: expected runs with one sampling time, got dt = {sorted(dts)}")
    dt = runs[0].dt
    if fps is None:
        fps = min(30.0, 1.0 / (stride * dt))
    elif isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 120:
        raise ConfigurationError(f"fps: expected a number in (0, 120], got {fps!r}")
    if titles is not None and (len(titles) != len(runs) or not all(isinstance(t, str) for t in titles)):
        raise ConfigurationError(f"titles: expected {len(runs)} strings, got {titles!r}")

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width, height = int(round(_PANEL_INCHES[0] * dpi)) * len(runs), int(round(_PANEL_INCHES[1] * dpi))
    width, height = width + width % 2, height + height % 2  # even sizes for the MP4 encoder
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    scenes: list[_Scene | _ArmScene] = []
    for i, r in enumerate(runs):
        title = titles[i] if titles is not None else _default_title(r)
        if "urdf" in r.meta.get("model_params", {}):  # an arm from its URDF: its links in 3-D
            ax = fig.add_axes(((i + 0.02) / len(runs), 0.02, 0.96 / len(runs), 0.92), projection="3d")
            scenes.append(_ArmScene(ax, r, title))
            continue
        ax = fig.add_axes(((i + 0.12) / len(runs), 0.12, 0.84 / len(runs), 0.8))
        scenes.append(_Scene(ax, r, title, corridor))
    frames = frame_count(runs, stride)
    writer = _writer(suffix, fps)
    target.parent.mkdir(parents=True, exist_ok=True)
    with writer.saving(fig, str(target), dpi):
        for f in range(frames):
            k = f * stride
            for scene in scenes:
                scene.draw(min(k, scene.result.steps - 1))
            writer.grab_frame()
    return AnimationFile(path=target, frames=frames, width=width, height=height, fps=float(fps))


# -- helpers ----------------------------------------------------------------------------------
def _as_runs(results: Any) -> list[SimulationResult]:
    runs = [results] if isinstance(results, SimulationResult) else list(results) if isinstance(results, Sequence) else None
    if not runs:
        raise ConfigurationError(f"results: expected a SimulationResult or a non-empty sequence of them, got {results!r}")
    for i, r in enumerate(runs):
        if not isinstance(r, SimulationResult):
            raise ConfigurationError(f"results[{i}]: expected an mpfc.SimulationResult, got {type(r).__name__}")
        if r.steps == 0:
            raise ConfigurationError(f"results[{i}]: expected a result with at least one step, got 0 steps")
        if r.prediction.ndim != 3 or r.prediction.shape[0] != r.steps or r.path_samples.ndim != 2 or not r.path_samples.size:
            raise ConfigurationError(
                f"results[{i}]: no recorded prediction or path samples (a result saved by an older mpfc); "
                "run it again with mpfc.simulate"
            )
    return runs


def _stride(stride: Any) -> int:
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ConfigurationError(f"stride: expected an integer >= 1, got {stride!r}")
    return int(stride)


def _writer(suffix: str, fps: float) -> Any:
    from matplotlib import animation

    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)  # type: ignore[arg-type]  # any positive fps works; the stubs say int
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise ConfigurationError("out: an .mp4 needs the imageio-ffmpeg package (pip install 'mpfc[animate]'); "
                                 "a .gif needs only Pillow") from exc
    import matplotlib as mpl

    mpl.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
    return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])  # type: ignore[arg-type]


def _default_title(r: SimulationResult) -> str:
    model = r.meta.get("model")
    return _KIND_LABEL.get(r.kind, r.kind) + (f" ({model})" if model else "")


def _plane_indices(r: SimulationResult) -> tuple[int, int]:
    idx = [int(i) for i in r.meta.get("projection_indices", [0, 1])]
    ny = r.prediction.shape[2]
    if len(idx) >= 2:
        return idx[0], idx[1]
    return (0, 1) if ny >= 2 else (0, 0)


class _Scene:
    """One panel: the static path and limits, and the artists updated per frame."""

    def __init__(self, ax: Any, r: SimulationResult, title: str, corridor: Corridor | None = None) -> None:
        self.ax, self.result = ax, r
        self.i, self.j = _plane_indices(r)
        self.model = str(r.meta.get("model", ""))
        self.params = dict(r.meta.get("model_params", {}))
        path = r.path_samples[:, 1:]
        self.path_theta = r.path_samples[:, 0]
        self.path_xy = path[:, [self.i, self.j]]
        self.traj = r.prediction[:, 0, :][:, [self.i, self.j]]  # h(x_k): the first predicted node is the measurement
        pts = np.vstack([self.path_xy, self.traj, r.prediction[:, :, [self.i, self.j]].reshape(-1, 2)])
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if self.model == "two_link_arm":  # the base and the elbow are part of the picture
            l1 = float(self.params.get("l1", 1.0))
            elbows = l1 * np.column_stack([np.cos(r.x[:, 0]), np.sin(r.x[:, 0])])
            lo, hi = np.minimum(np.minimum(lo, 0.0), elbows.min(axis=0)), np.maximum(np.maximum(hi, 0.0), elbows.max(axis=0))
        span = float(max(hi - lo))
        self.scale = span if span > 0 else 1.0
        body = self._body_extent()
        pad = 0.08 * self.scale + body
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.set_title(title, fontsize="medium")
        names = r.meta.get("output_names")
        ax.set_xlabel(names[self.i] if names else f"y{self.i + 1}")
        ax.set_ylabel(names[self.j] if names else f"y{self.j + 1}")
        ax.plot(self.path_xy[:, 0], self.path_xy[:, 1], color="0.75", linewidth=5.0, solid_capstyle="round",
                zorder=1, gid="path")
        if corridor is not None:
            self._corridor_edges(corridor)
        (self.trail,) = ax.plot([], [], color="black", linewidth=1.2, zorder=3, gid="trajectory")
        (self.pred,) = ax.plot([], [], linestyle="--", marker="o", markersize=2.5, color="tab:blue", linewidth=1.0,
                               zorder=4, gid="prediction")
        (self.marker,) = ax.plot([], [], marker="D", markersize=6, color="tab:red", linestyle="none", zorder=8,
                                 gid="theta")
        self.text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize="small", family="monospace",
                            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
        self.shapes: list[Any] = []

    def _corridor_edges(self, corridor: Corridor) -> None:
        """The corridor's left and right edges: the path shifted along its left normal in the plane."""
        if not isinstance(corridor, Corridor):
            raise ConfigurationError(f"corridor: expected an mpfc.Corridor, got {type(corridor).__name__}")
        tangent = np.gradient(self.path_xy, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-300)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])  # left of the direction of travel
        for side, sign in ((corridor._left, 1.0), (corridor._right, -1.0)):
            edge = self.path_xy + sign * np.asarray(side(self.path_theta), dtype=float).reshape(-1, 1) * normal
            self.ax.plot(edge[:, 0], edge[:, 1], color="tab:orange", linewidth=0.8, zorder=2, gid="corridor")

    def _body_extent(self) -> float:
        if self.model == "bicycle":
            return 0.9 * float(self.params.get("wheelbase", 2.5))
        if self.model in ("unicycle", "xy_table") or not self.model:
            return 0.03 * self.scale
        return 0.02 * self.scale

    def draw(self, k: int) -> None:
        r = self.result
        self.trail.set_data(self.traj[: k + 1, 0], self.traj[: k + 1, 1])
        p = r.prediction[k][:, [self.i, self.j]]
        self.pred.set_data(p[:, 0], p[:, 1])
        theta = float(r.theta[k])
        if np.isfinite(theta):
            ref = np.array([np.interp(theta, self.path_theta, self.path_xy[:, c]) for c in range(2)])
            self.marker.set_data([ref[0]], [ref[1]])
        label = "theta" if r.kind == "path_following" else "theta_ref"
        self.text.set_text(f"t = {r.t[k]:5.2f} s\n{label} = {theta:.3f}\nerror = {r.path_error[k]:.2e}")
        for s in self.shapes:
            s.remove()
        self.shapes = self._system(np.asarray(r.x[k], dtype=float), self.traj[k])

    # -- the system, to scale ------------------------------------------------------------------
    def _system(self, x: np.ndarray, y: np.ndarray) -> list[Any]:
        from matplotlib.patches import Circle, Polygon

        ax = self.ax
        if self.model == "unicycle" or (x.size == 3 and self.model.startswith("unicycle")):
            return self._robot(x[0], x[1], x[2])
        if self.model == "bicycle":
            return self._car(x[0], x[1], x[2], x[3])
        if self.model == "two_link_arm":
            l1 = float(self.params.get("l1", 1.0))
            elbow = l1 * np.array([math.cos(x[0]), math.sin(x[0])])
            xs, ys = [0.0, elbow[0], y[0]], [0.0, elbow[1], y[1]]
            (links,) = ax.plot(xs, ys, color="tab:orange", linewidth=4.0, solid_capstyle="round", zorder=5,
                               marker="o", markersize=7, markerfacecolor="white", markeredgecolor="black", gid="system")
            base = Polygon(self.scale * np.array([[-0.06, -0.04], [0.06, -0.04], [0.0, 0.0]]),
                           closed=True, color="0.3", zorder=4, gid="system")
            ax.add_patch(base)
            return [links, base]
        if self.model == "xy_table":
            x0, x1 = ax.get_xlim()
            y0, y1 = ax.get_ylim()
            (gx,) = ax.plot([y[0], y[0]], [y0, y1], color="tab:green", linewidth=1.5, alpha=0.6, zorder=2, gid="system")
            (gy,) = ax.plot([x0, x1], [y[1], y[1]], color="tab:green", linewidth=1.5, alpha=0.6, zorder=2, gid="system")
            tool = Circle((y[0], y[1]), 0.02 * self.scale, facecolor="white", edgecolor="tab:green", linewidth=2.0,
                          zorder=5, gid="system")
            ax.add_patch(tool)
            return [gx, gy, tool]
        mass = Circle((y[0], y[1]), 0.02 * self.scale, facecolor="tab:purple", edgecolor="black", zorder=5, gid="system")
        ax.add_patch(mass)
        return [mass]

    def _robot(self, px: float, py: float, psi: float) -> list[Any]:
        from matplotlib.patches import Circle, Polygon

        rad = 0.03 * self.scale
        c, s = math.cos(psi), math.sin(psi)
        body = Circle((px, py), rad, facecolor="tab:blue", edgecolor="black", alpha=0.85, zorder=5, gid="system")
        tip = np.array([[px + rad * c, py + rad * s], [px - 0.4 * rad * c - 0.6 * rad * s, py - 0.4 * rad * s + 0.6 * rad * c],
                        [px - 0.4 * rad * c + 0.6 * rad * s, py - 0.4 * rad * s - 0.6 * rad * c]])
        nose = Polygon(tip,
                       closed=True, facecolor="white", edgecolor="none", zorder=6, gid="system")
        wheels = [self._rect(px - side * 1.05 * rad * s, py + side * 1.05 * rad * c, psi, 0.9 * rad, 0.25 * rad, "0.15")
                  for side in (1, -1)]
        for w in wheels:
            self.ax.add_patch(w)
        self.ax.add_patch(body)
        self.ax.add_patch(nose)
        return [body, nose, *wheels]

    def _car(self, px: float, py: float, psi: float, delta: float) -> list[Any]:
        lw = float(self.params.get("wheelbase", 2.5))
        width, rear, front = 0.72 * lw, 0.28 * lw, 0.32 * lw  # a 2.5 m wheelbase: 4.0 m long, 1.8 m wide
        c, s = math.cos(psi), math.sin(psi)
        mid = (lw + front - rear) / 2
        body = self._rect(px + mid * c, py + mid * s, psi, lw + front + rear, width, "tab:red", alpha=0.55)
        wheel_l, wheel_w = 0.26 * lw, 0.09 * lw
        parts = [body]
        for ax_pos, steer in ((0.0, 0.0), (lw, delta)):
            for side in (1, -1):
                wx = px + ax_pos * c - side * 0.4 * width * s
                wy = py + ax_pos * s + side * 0.4 * width * c
                parts.append(self._rect(wx, wy, psi + steer, wheel_l, wheel_w, "0.1"))
        for p in parts:
            self.ax.add_patch(p)
        return parts

    @staticmethod
    def _rect(cx: float, cy: float, angle: float, length: float, width: float, color: str, alpha: float = 1.0) -> Any:
        from matplotlib.patches import Polygon

        c, s = math.cos(angle), math.sin(angle)
        corners = [(sx * length / 2, sy * width / 2) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        pts = [[cx + a * c - b * s, cy + a * s + b * c] for a, b in corners]
        return Polygon(pts, closed=True, facecolor=color, edgecolor="black", linewidth=0.6, alpha=alpha, zorder=5,
                       gid="system")


class _ArmScene:
    """A 3-D panel of a URDF arm: the chain's link origins, the tool path, trajectory, prediction and theta."""

    def __init__(self, ax: Any, r: SimulationResult, title: str) -> None:
        import casadi as ca

        from mpfc.models.urdf import robot_chain

        p = dict(r.meta["model_params"])
        chain = robot_chain(p["urdf"], base=p["base"], tool=p["tool"], joints=p["joints"])
        q = ca.SX.sym("q", chain.dof)
        frames = chain.link_frames()
        self.links = ca.Function("links", [q], [ca.horzcat(*[chain.transform(f, q)[:3, 3] for f in frames])])
        self.ax, self.result, self.n = ax, r, chain.dof
        self.path = r.path_samples[:, 1:4]
        self.path_theta = r.path_samples[:, 0]
        self.traj = r.prediction[:, 0, :3]
        arm = np.vstack([np.asarray(self.links(x[: self.n])).T for x in r.x[:: max(1, r.steps // 20)]])
        pts = np.vstack([self.path, self.traj, arm, np.zeros((1, 3))])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, half = (lo + hi) / 2, float(max(hi - lo)) / 2 * 1.05
        for setter, c in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
            setter(mid[c] - half, mid[c] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.plot(*self.path.T, color="0.6", linewidth=3.0, gid="path")
        (self.trail,) = ax.plot([], [], [], color="black", linewidth=1.0, gid="trajectory")
        (self.pred,) = ax.plot([], [], [], linestyle="--", marker="o", markersize=2.0, color="tab:blue", gid="prediction")
        (self.marker,) = ax.plot([], [], [], marker="D", markersize=5, color="tab:red", linestyle="none", gid="theta")
        (self.arm,) = ax.plot([], [], [], color="tab:orange", linewidth=3.0, marker="o", markersize=4,
                              markerfacecolor="white", markeredgecolor="black", gid="system")
        self.text = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize="small", family="monospace")

    def draw(self, k: int) -> None:
        r = self.result
        self.trail.set_data_3d(*self.traj[: k + 1].T)
        self.pred.set_data_3d(*r.prediction[k][:, :3].T)
        theta = float(r.theta[k])
        if np.isfinite(theta):
            ref = [np.interp(theta, self.path_theta, self.path[:, c]) for c in range(3)]
            self.marker.set_data_3d([ref[0]], [ref[1]], [ref[2]])
        self.arm.set_data_3d(*np.asarray(self.links(r.x[k][: self.n])))
        label = "theta" if r.kind == "path_following" else "theta_ref"
        self.text.set_text(f"t = {r.t[k]:5.2f} s\n{label} = {theta:.3f}\nerror = {r.path_error[k]:.2e}")
