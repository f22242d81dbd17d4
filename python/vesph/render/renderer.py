"""Screen-space fluid rendering (van der Laan, Green and Sainz 2009), one frame at a time.

Passes, each a shader in shaders/:
  1. scene      sky gradient (sky_fs) then the floor and walls of the domain box (box_*),
                colour + linear depth; then the obstacles, if any: their particles' sphere
                depth (sphere_vs + depth_fs), smoothed as the fluid's, shaded as an opaque
                solid (solid_fs) with its depth;
  2. depth      sphere impostors (sphere_vs + depth_fs): nearest fluid surface per pixel in
                front of the obstacles, linear eye depth and the exact gl_FragDepth of the
                ray-sphere hit;
  3. thickness  the same impostors, additively blended chord lengths (thickness_fs), of
                the fluid in front of the obstacles;
  4. smoothing  separable bilateral filter (bilateral_fs) or curvature flow
                (curvature_flow_fs) of the depth;
  5. composite  normals from the smoothed depth, Fresnel, Beer-Lambert, specular
                (composite_fs), over the scene.
"""

from __future__ import annotations

import math
import time
from dataclasses import astuple, dataclass

import numpy as np

from vesph.errors import VesphError
from vesph.render.camera import Camera
from vesph.render.context import create_context, import_moderngl, program
from vesph.render.settings import RenderSettings

# Inward normal of each face of the domain box, named as the scene's walls are.
FACES = {
    "x-": (0, +1.0),
    "x+": (0, -1.0),
    "y-": (1, +1.0),
    "y+": (1, -1.0),
    "z-": (2, +1.0),
    "z+": (2, -1.0),
}


@dataclass
class RenderResult:
    """One rendered frame; the buffers (rows top-down, internal resolution) on request."""

    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray | None = None  # raw linear eye depth of the fluid, 0 = no fluid
    smoothed_depth: np.ndarray | None = None  # the same after smoothing
    thickness: np.ndarray | None = None  # fluid thickness along each ray, world units
    frag_depth: np.ndarray | None = None  # window-space depth buffer of the depth pass, [0, 1]
    obstacle_depth: np.ndarray | None = None  # smoothed linear eye depth of the obstacles
    timings: dict[str, float] | None = None  # seconds per pass (render(..., profile=True))


def nice_step(length: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) near ``length``."""
    if not length > 0.0:
        return 1.0
    k = math.floor(math.log10(length))
    return min((m * 10.0**k for m in (1, 2, 5, 10)), key=lambda s: abs(math.log(s / length)))


class Renderer:
    """GL resources for rendering frames of one size; reuse it for every frame of a run."""

    def __init__(self, settings: RenderSettings | None = None, ctx=None):
        self.mgl = import_moderngl()
        self.settings = s = settings or RenderSettings()
        self._own_ctx = ctx is None
        self.ctx = ctx or create_context()
        self.size = (s.width * s.supersample, s.height * s.supersample)
        with self.ctx:  # (every GL call in its own context: another may be current)
            self._programs()
            self._targets()
        self._box: tuple[np.ndarray, np.ndarray, list[str]] | None = None
        self._particles = None
        self._particle_vaos: tuple = ()
        # Obstacles: their particles (a buffer and its depth-pass vertex array), sphere
        # radius, and the GL targets of their depth, made on the first set_obstacles.
        self._obstacles: tuple = ()
        self._obstacle_count = 0
        self._obstacle_radius = 0.0
        self._solid_targets: dict = {}
        self._solid = None  # the texture holding their smoothed depth
        # The scene pass (sky, box, obstacles) is drawn again only when this changes: the
        # camera and the settings it was drawn with (None: the box or obstacles changed).
        self._scene_key = None

    # ---------------------------------------------------------------- setup

    def _programs(self) -> None:
        ctx = self.ctx
        self.p_sky = program(ctx, "fullscreen_vs.glsl", "sky_fs.glsl")
        self.p_box = program(ctx, "box_vs.glsl", "box_fs.glsl")
        self.p_depth = program(ctx, "sphere_vs.glsl", "depth_fs.glsl")
        self.p_thick = program(ctx, "sphere_vs.glsl", "thickness_fs.glsl")
        self.p_bilateral = program(ctx, "fullscreen_vs.glsl", "bilateral_fs.glsl")
        self.p_curvature = program(ctx, "fullscreen_vs.glsl", "curvature_flow_fs.glsl")
        self.p_composite = program(ctx, "fullscreen_vs.glsl", "composite_fs.glsl")
        self.p_solid = program(ctx, "fullscreen_vs.glsl", "solid_fs.glsl")
        self.fullscreen = {
            p: ctx.vertex_array(p, [])
            for p in (self.p_sky, self.p_bilateral, self.p_curvature, self.p_composite,
                      self.p_solid)
        }

    def _targets(self) -> None:
        ctx, (w, h) = self.ctx, self.size
        k = self.settings.thickness_downsample

        def tex(size, comps=1, dtype="f4", linear=False):
            t = ctx.texture(size, comps, dtype=dtype)
            t.filter = (self.mgl.LINEAR, self.mgl.LINEAR) if linear else (self.mgl.NEAREST,) * 2
            t.repeat_x = t.repeat_y = False
            return t

        self.scene_color = tex((w, h), 4, "f1", linear=True)
        self.scene_depth = tex((w, h))
        self.scene_fbo = ctx.framebuffer(
            [self.scene_color, self.scene_depth], ctx.depth_texture((w, h))
        )
        self.fluid_depth = tex((w, h))
        self.fluid_zbuf = ctx.depth_texture((w, h))
        self.depth_fbo = ctx.framebuffer([self.fluid_depth], self.fluid_zbuf)
        self.ping = [tex((w, h)), tex((w, h))]
        self.ping_fbo = [ctx.framebuffer([t]) for t in self.ping]
        self.thickness = tex((max(w // k, 1), max(h // k, 1)), linear=True)
        self.thick_fbo = ctx.framebuffer([self.thickness])
        self.final = tex((w, h), 4, "f1")
        self.final_fbo = ctx.framebuffer([self.final])
        self._tex = tex

    def _solid_fbos(self) -> None:
        """The obstacles' depth targets: raw sphere depth + depth buffer, a smoothing pair."""
        if not self._solid_targets:
            ctx, size, t = self.ctx, self.size, self._solid_targets
            t["raw"], t["zbuf"] = self._tex(size), ctx.depth_texture(size)
            t["fbo"] = ctx.framebuffer([t["raw"]], t["zbuf"])
            for i in (0, 1):
                t[f"ping{i}"] = self._tex(size)
                t[f"ping_fbo{i}"] = ctx.framebuffer([t[f"ping{i}"]])

    def set_box(self, lo, hi, walls=("z-",)) -> None:
        """The domain box [lo, hi] and which of its faces are drawn ('x-', ..., 'z+')."""
        unknown = [w for w in walls if w not in FACES]
        if unknown:
            raise VesphError(f"unknown wall names {unknown} (expected {sorted(FACES)})")
        box = (np.array(lo, np.float64), np.array(hi, np.float64), list(walls))  # (copies)
        old = self._box
        if old is None or not (np.array_equal(old[0], box[0]) and np.array_equal(old[1], box[1])
                               and old[2] == box[2]):
            self._box, self._scene_key = box, None

    def _box_vao(self, camera: Camera):
        """(vao, buffer) of the walls whose inside faces the camera (the far ones), or None."""
        if self._box is None:
            return None
        lo, hi, walls = self._box
        rows = []
        for wall in walls:
            axis, sign = FACES[wall]
            plane = lo[axis] if sign > 0 else hi[axis]
            if sign * (camera.position[axis] - plane) <= 0.0:
                continue  # a near wall: the camera sees its outside, it would hide the fluid
            a, b = [i for i in range(3) if i != axis]
            normal = np.zeros(3)
            normal[axis] = sign
            kind = 0.0 if wall == "z-" else 1.0
            corners = []
            for ua, ub in ((0, 0), (1, 0), (1, 1), (0, 0), (1, 1), (0, 1)):
                p = np.empty(3)
                p[axis], p[a], p[b] = plane, (lo[a], hi[a])[ua], (lo[b], hi[b])[ub]
                corners.append(np.concatenate([p, normal, [kind]]))
            rows.extend(corners)
        if not rows:
            return None
        buf = self.ctx.buffer(np.asarray(rows, dtype="f4").tobytes())
        vao = self.ctx.vertex_array(
            self.p_box, [(buf, "3f 3f 1f", "in_position", "in_normal", "in_kind")]
        )
        return vao, buf

    def set_obstacles(self, positions=None, radius: float | None = None) -> None:
        """Solid bodies drawn in the scene pass: particles (M, 3) as spheres of ``radius``
        (their depth smoothed into one surface), opaque, in ``obstacle_color``. None or no
        particles: no obstacles. The fluid in front of them covers them, and they hide the
        fluid behind them."""
        with self.ctx:  # (current: another renderer's context may be)
            self._set_obstacles(positions, radius)

    def _set_obstacles(self, positions, radius: float | None) -> None:
        for obj in self._obstacles:
            obj.release()
        self._obstacles, self._obstacle_count, self._scene_key = (), 0, None
        pos = np.zeros((0, 3), "f4") if positions is None else positions
        pos = np.ascontiguousarray(pos, dtype="f4").reshape(-1, 3)
        pos = pos[np.isfinite(pos).all(axis=1)]
        if not len(pos):
            return
        if radius is None or not 0.0 < radius < math.inf:
            raise VesphError(f"obstacle particle radius must be positive, got {radius}")
        buf = self.ctx.buffer(pos.tobytes())
        vao = self.ctx.vertex_array(self.p_depth, [(buf, "3f/i", "in_center")])
        self._obstacles, self._obstacle_count = (vao, buf), len(pos)
        self._obstacle_radius = float(radius)
        self._solid_fbos()

    def _smoothing_uniforms(self, radius: float) -> None:
        """The smoothing filters' lengths for spheres of ``radius``."""
        s = self.settings
        for p in (self.p_bilateral, self.p_curvature):
            _set_uniforms(p, {
                "world_radius": s.filter_radius * radius,
                "depth_sigma": s.depth_sigma * radius,
                "max_jump": s.curvature_max_jump * radius,
            })

    def _solid_depth(self) -> None:
        """The obstacles' smoothed depth for the camera of the uniforms set: the depth pass
        of their spheres, then the fluid's smoothing."""
        mgl, t = self.mgl, self._solid_targets
        _set_uniforms(self.p_depth, {"radius": self._obstacle_radius, "clip_solid": False})
        self.fluid_depth.use(4)  # not the obstacles' own targets on the unit it could sample
        self._smoothing_uniforms(self._obstacle_radius)
        t["fbo"].use()
        t["fbo"].clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(mgl.DEPTH_TEST)
        self._obstacles[0].render(mgl.TRIANGLE_STRIP, vertices=4, instances=self._obstacle_count)
        self.ctx.disable(mgl.DEPTH_TEST)
        self._solid = self._smooth(t["raw"], [t["ping0"], t["ping1"]],
                                   [t["ping_fbo0"], t["ping_fbo1"]])

    def _scene(self, camera: Camera, radius: float) -> None:
        """Pass 1: sky at infinity, the far walls and the floor, then the obstacles (their
        depth first, made with the uniforms of the obstacles' spheres, then those of the
        fluid's of ``radius`` put back)."""
        ctx, mgl = self.ctx, self.mgl
        solid = self._obstacle_count > 0
        if solid:
            ctx.disable(mgl.BLEND | mgl.CULL_FACE)
            self._solid_depth()
            _set_uniforms(self.p_depth, {"radius": radius})
            self._smoothing_uniforms(radius)
            self._solid.use(4)
        self.scene_fbo.use()
        self.scene_fbo.clear(depth=1.0)
        ctx.disable(mgl.DEPTH_TEST | mgl.BLEND | mgl.CULL_FACE)
        self.fullscreen[self.p_sky].render(mgl.TRIANGLES, vertices=3)
        box = self._box_vao(camera)
        if box is not None:
            ctx.enable(mgl.DEPTH_TEST)
            box[0].render(mgl.TRIANGLES)
            for obj in box:
                obj.release()
        if solid:
            ctx.enable(mgl.DEPTH_TEST)
            _set_uniforms(self.p_solid, {"solid_depth": 4})
            self.fullscreen[self.p_solid].render(mgl.TRIANGLES, vertices=3)

    def _upload(self, positions: np.ndarray) -> int:
        """Copy finite particle positions to the GPU; returns how many."""
        pos = np.ascontiguousarray(positions, dtype="f4").reshape(-1, 3)
        pos = pos[np.isfinite(pos).all(axis=1)] if not np.isfinite(pos).all() else pos
        nbytes = max(pos.nbytes, 12)
        if self._particles is None or self._particles.size < nbytes:
            if self._particles is not None:
                for vao in self._particle_vaos:
                    vao.release()
                self._particles.release()
            self._particles = self.ctx.buffer(reserve=max(nbytes, 12 * 1024))
            self._particle_vaos = tuple(
                self.ctx.vertex_array(p, [(self._particles, "3f/i", "in_center")])
                for p in (self.p_depth, self.p_thick)
            )
        if pos.size:
            self._particles.write(pos.tobytes())
        return pos.shape[0]

    # ---------------------------------------------------------------- frame

    def render(
        self,
        positions,
        camera: Camera,
        radius: float,
        spacing: float | None = None,
        buffers: bool = False,
        profile: bool = False,
    ) -> RenderResult:
        """Render particles (N, 3) as spheres of ``radius`` seen by ``camera``.

        spacing: the particle spacing dp, which turns summed chords into fluid thickness
        (default radius / radius_factor). buffers: also read back depth/thickness maps.
        profile: wait for the GPU after each pass and record its time in result.timings.
        """
        with self.ctx:  # (current: another renderer's context may be)
            return self._render(positions, camera, radius, spacing, buffers, profile)

    def _render(self, positions, camera: Camera, radius: float, spacing: float | None,
                buffers: bool, profile: bool) -> RenderResult:
        s, ctx, mgl = self.settings, self.ctx, self.mgl
        if not radius > 0.0:
            raise VesphError(f"particle radius must be positive, got {radius}")
        spacing = spacing or radius / s.radius_factor
        if not 0.0 < spacing < math.inf:  # a negative one drew negative thickness
            raise VesphError(f"particle spacing must be positive, got {spacing}")
        w, h = self.size
        view, proj = camera.view(), camera.projection(w / h)
        view_to_world = camera.view_to_world()
        focal = (proj[0, 0], proj[1, 1])
        proj_scale = 0.5 * h * proj[1, 1]
        clock = _PassClock(ctx if profile else None)
        n = self._upload(positions)
        clock.lap("upload")
        uniforms = {
            "view": view,
            "proj": proj,
            "view_to_world": view_to_world,
            "radius": radius,
            "focal": focal,
            "light_dir": s.light_dir,
            "ambient": s.ambient,
            "sky_top": s.sky_top,
            "sky_horizon": s.sky_horizon,
            "ground": s.ground,
            "floor_a": s.floor_a,
            "floor_b": s.floor_b,
            "wall_color": s.wall_color,
            "checker_size": s.checker_size or self._checker_size(),
            "fluid_color": s.fluid_color,
            "absorption": s.absorption,
            "fresnel_f0": s.fresnel_f0,
            "refraction": s.refraction,
            "refraction_depth": s.refraction_depth,
            "specular": s.specular,
            "shininess": s.shininess,
            "proj_scale": proj_scale,
            "world_radius": s.filter_radius * radius,
            "depth_sigma": s.depth_sigma * radius,
            "max_radius_px": s.max_filter_px,
            "max_jump": s.curvature_max_jump * radius,
            "obstacle_color": s.obstacle_color,
            "obstacle_specular": s.obstacle_specular,
            "obstacle_shininess": s.obstacle_shininess,
        }
        for p in (
            self.p_sky,
            self.p_box,
            self.p_depth,
            self.p_thick,
            self.p_bilateral,
            self.p_curvature,
            self.p_composite,
            self.p_solid,
        ):
            _set_uniforms(p, uniforms)
        # The thickness spheres are larger (the same volume per particle, spread wider),
        # counted only where the depth pass (texture unit 0 in pass 3) found fluid.
        r_thick = s.thickness_radius_scale * radius
        _set_uniforms(self.p_thick, {
            "radius": r_thick,
            "volume_scale": spacing**3 / (4.0 / 3.0 * math.pi * r_thick**3),
            "depth_tex": 0,
            "downsample": s.thickness_downsample,
        })

        # 1. scene: sky, far walls and floor, obstacles; kept while camera and settings stay.
        solid = self._obstacle_count > 0
        key = (view.tobytes(), proj.tobytes(), astuple(s))
        if key != self._scene_key:
            self._scene(camera, radius)
            self._scene_key = key
        ctx.disable(mgl.BLEND | mgl.CULL_FACE)  # as the scene pass leaves them, drawn or kept
        # The obstacles' depth (texture unit 4): the fluid passes keep to what is in front.
        if solid:
            self._solid.use(4)
        for p in (self.p_depth, self.p_thick, self.p_composite):
            _set_uniforms(p, {"clip_solid": solid, "solid_depth": 4})
        clock.lap("scene")

        # 2. depth: nearest sphere surface per pixel (in front of the obstacles).
        self.depth_fbo.use()
        self.depth_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        if n:
            self._particle_vaos[0].render(mgl.TRIANGLE_STRIP, vertices=4, instances=n)
        clock.lap("depth")

        # 3. thickness: every sphere's chord, summed.
        self.thick_fbo.use()
        self.thick_fbo.clear(0.0, 0.0, 0.0, 0.0)
        ctx.disable(mgl.DEPTH_TEST)
        ctx.enable(mgl.BLEND)
        ctx.blend_func = mgl.ONE, mgl.ONE
        self.fluid_depth.use(0)
        if n:
            self._particle_vaos[1].render(mgl.TRIANGLE_STRIP, vertices=4, instances=n)
        ctx.disable(mgl.BLEND)
        clock.lap("thickness")

        # 4. smoothing of the depth.
        smoothed = self._smooth(self.fluid_depth, self.ping, self.ping_fbo)
        clock.lap("smoothing")

        # 5. composite.
        self.final_fbo.use()
        for unit, tex in enumerate((self.scene_color, self.scene_depth, smoothed, self.thickness)):
            tex.use(unit)
        _set_uniforms(
            self.p_composite,
            {"scene_color": 0, "scene_depth": 1, "fluid_depth": 2, "thickness_tex": 3},
        )
        self.fullscreen[self.p_composite].render(mgl.TRIANGLES, vertices=3)
        clock.lap("composite")

        image = np.frombuffer(self.final_fbo.read(components=3), np.uint8).reshape(h, w, 3)[::-1]
        k = s.supersample
        if k > 1:
            image = image.reshape(h // k, k, w // k, k, 3).mean(axis=(1, 3)).round()
        result = RenderResult(np.ascontiguousarray(image, dtype=np.uint8))
        clock.lap("readback")
        result.timings = clock.laps if profile else None
        if buffers:
            result.depth = _read_f4(self.fluid_depth)
            result.smoothed_depth = _read_f4(smoothed)
            result.thickness = _read_f4(self.thickness)
            result.frag_depth = _read_f4(self.fluid_zbuf)
            if solid:
                result.obstacle_depth = _read_f4(self._solid)
        return result

    def _smooth(self, src, ping, ping_fbo):
        """Smooth the depth in texture ``src`` through the pair ``ping`` (its framebuffers
        ``ping_fbo``); returns the texture holding the result (``src`` if no smoothing)."""
        s, mgl = self.settings, self.mgl
        iterations = {"bilateral": s.smoothing_iterations, "curvature_flow": s.curvature_iterations}
        steps = iterations.get(s.smoothing, 0)
        if steps <= 0:
            return src
        for i in range(steps):
            if s.smoothing == "bilateral":
                passes = [(self.p_bilateral, {"direction": d}) for d in ((1, 0), (0, 1))]
            else:
                passes = [(self.p_curvature, {"dt": s.curvature_dt})]
            for prog, extra in passes:
                dst = 1 if src is ping[0] else 0
                ping_fbo[dst].use()
                src.use(0)
                _set_uniforms(prog, {"depth_tex": 0, **extra})
                self.fullscreen[prog].render(mgl.TRIANGLES, vertices=3)
                src = ping[dst]
        return src

    def _checker_size(self) -> float:
        if self._box is None:
            return 0.1
        lo, hi, _ = self._box
        return nice_step(float(np.max(hi - lo)) / 12.0)

    def release(self) -> None:
        """Free the GL objects, and the context if this renderer made it."""
        if self._own_ctx:
            self.ctx.release()
            return
        with self.ctx:
            self._release_objects()

    def _release_objects(self) -> None:
        done = set()  # each object once (self._solid is one of the obstacles' targets)
        for value in vars(self).values():
            group = value.values() if isinstance(value, dict) else value
            for obj in group if isinstance(group, (list, tuple, type({}.values()))) else [value]:
                if obj is not self.ctx and hasattr(obj, "glo") and hasattr(obj, "release"):
                    if id(obj) not in done:
                        done.add(id(obj))
                        obj.release()

    def __enter__(self) -> Renderer:  # noqa: PYI034
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class _PassClock:
    """Wall time per pass, waiting for the GPU at each lap (only when given a context)."""

    def __init__(self, ctx):
        self.ctx, self.laps = ctx, {}
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.ctx is not None:
            self.ctx.finish()
            now = time.perf_counter()
            self.laps[name] = now - self.t
            self.t = now


def _read_f4(tex) -> np.ndarray:
    w, h = tex.size
    return np.frombuffer(tex.read(), np.float32).reshape(h, w)[::-1].copy()


def _set_uniforms(prog, values: dict) -> None:
    """Set the uniforms that ``prog`` uses (the linker drops unused ones)."""
    for name, value in values.items():
        uniform = prog.get(name, None)
        if uniform is None:
            continue
        arr = np.asarray(value)
        if arr.ndim == 2:  # matrices: row-major numpy -> column-major GL
            uniform.write(arr.T.astype("f4").tobytes())
        elif arr.dtype.kind in "iub":
            uniform.value = tuple(int(v) for v in arr) if arr.ndim else int(arr)
        else:
            uniform.value = tuple(float(v) for v in arr) if arr.ndim else float(arr)
