"""Screen-space fluid renderer: coverage, depth order, thickness, smoothing, run dirs, errors.

Runs headless on EGL (Mesa llvmpipe without a GPU). Skipped only when moderngl or an
OpenGL context is genuinely unavailable (scripts/install-system-deps.sh installs Mesa).
"""

import argparse
import importlib.util
import math

import numpy as np
import pytest
from vesph.errors import FrameError, VesphError
from vesph.io import write_frame, write_json_atomic
from vesph.render.camera import Camera, auto_camera, box_corners
from vesph.render.settings import RenderSettings

moderngl = pytest.importorskip(
    "moderngl", reason="moderngl not installed (pip install vesph[render])"
)


@pytest.fixture(scope="module")
def ctx():
    from vesph.render.context import create_context

    try:
        context = create_context()
    except VesphError as e:
        pytest.skip(f"no headless OpenGL context: {e}")
    yield context
    context.release()


def ball(center, radius, dp):
    """Lattice particles of spacing dp inside a sphere."""
    n = math.ceil(radius / dp) + 1
    g = (np.arange(-n, n + 1) + 0.5) * dp
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return (p[np.linalg.norm(p, axis=1) < radius] + center).astype(np.float32)


def render(ctx, positions, camera, dp=0.01, **settings):
    from vesph.render.renderer import Renderer

    s = RenderSettings(**{"width": 320, "height": 240, **settings})
    r = Renderer(s, ctx=ctx)
    try:
        return r.render(positions, camera, s.radius_factor * dp, dp, buffers=True)
    finally:
        r.release()


def projected_radius_px(radius, distance, fov, height):
    """Radius in pixels of a sphere's silhouette seen from ``distance`` on the axis."""
    half = math.asin(radius / distance)
    return math.tan(half) / math.tan(math.radians(fov) / 2) * height / 2


def test_blob_covers_its_projected_area(ctx):
    dp, radius, dist = 0.01, 0.1, 1.0
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    # Opaque red fluid: every fluid pixel is red, the sky and floor are not.
    res = render(
        ctx,
        ball((0, 0, 0), radius, dp),
        cam,
        dp,
        fluid_color=(1.0, 0.0, 0.0),
        absorption=(1e4, 1e4, 1e4),
        specular=0.0,
        fresnel_f0=0.0,
    )
    expected = math.pi * projected_radius_px(radius, dist, 40, 240) ** 2
    covered = np.count_nonzero(res.depth > 0)
    assert covered == pytest.approx(expected, rel=0.25)
    img = res.image.astype(int)
    red = (img[..., 0] > img[..., 1] + 60) & (img[..., 0] > img[..., 2] + 60)
    assert np.count_nonzero(red) == pytest.approx(expected, rel=0.25)
    # The blob is centred: its pixels' centroid is the image centre.
    ys, xs = np.nonzero(res.depth > 0)
    assert abs(xs.mean() - 159.5) < 2 and abs(ys.mean() - 119.5) < 2


def test_depth_increases_away_from_the_camera(ctx):
    dp, radius = 0.01, 0.05
    cam = Camera((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=40, near=0.05, far=10)
    near_c, far_c = np.array([-0.15, 1.0, 0.0]), np.array([0.3, 2.0, 0.0])
    res = render(ctx, np.concatenate([ball(near_c, radius, dp), ball(far_c, radius, dp)]), cam)
    proj = cam.projection(320 / 240)

    def pixel(p):
        clip = proj @ cam.view() @ np.append(p, 1.0)
        ndc = clip[:3] / clip[3]
        return int((1 - ndc[1]) / 2 * 240), int((ndc[0] + 1) / 2 * 320)

    d_near, d_far = res.depth[pixel(near_c)], res.depth[pixel(far_c)]
    # Eye depth of the front surface: centre distance minus (about) the blob radius.
    assert d_near == pytest.approx(1.0 - radius, abs=1.5 * dp)
    assert d_far == pytest.approx(2.0 - radius, abs=1.5 * dp)
    # The hardware depth buffer (gl_FragDepth) orders them too, and matches the projection.
    z_near, z_far = res.frag_depth[pixel(near_c)], res.frag_depth[pixel(far_c)]
    assert 0.0 < z_near < z_far < 1.0
    expected = 0.5 * (proj[2, 2] * -d_near + proj[2, 3]) / d_near + 0.5
    assert z_near == pytest.approx(expected, abs=1e-5)


def test_nearer_blob_hides_the_farther_one(ctx):
    dp, radius = 0.01, 0.06
    cam = Camera((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=40, near=0.05, far=10)
    # Far blob drawn first, near blob second and then the other way: same nearest depth.
    far, near = ball((0, 2.0, 0), 0.2, dp), ball((0, 1.0, 0), radius, dp)
    for pos in (np.concatenate([far, near]), np.concatenate([near, far])):
        res = render(ctx, pos, cam)
        assert res.depth[120, 160] == pytest.approx(1.0 - radius, abs=1.5 * dp)


def test_thickness_is_the_fluid_depth_along_the_ray(ctx):
    dp, radius, dist = 0.01, 0.1, 1.0
    # A rotated lattice, so no pixel's ray runs down a gap between particle columns.
    c, s = math.cos(0.5), math.sin(0.5)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, c, -s], [0, s, c]]
    )
    pos = (ball((0, 0, 0), radius, dp) @ rot.T).astype(np.float32)
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    res = render(ctx, pos, cam)
    # Through the middle the fluid is a diameter thick.
    assert res.thickness[112:129, 152:169].mean() == pytest.approx(2 * radius, rel=0.1)
    # Integrated over the image: the fluid's volume, N dp^3 (pixel area at the blob's depth).
    pixel = dist / (0.5 * 240 * cam.projection(320 / 240)[1, 1])
    assert res.thickness.sum() * pixel**2 == pytest.approx(len(pos) * dp**3, rel=0.1)
    assert res.thickness.min() >= 0.0
    assert np.all(res.thickness[res.depth == 0] == 0.0)


@pytest.mark.parametrize("smoothing", ["bilateral", "curvature_flow"])
def test_smoothing_reduces_roughness_and_keeps_the_silhouette(ctx, smoothing):
    dp = 0.01
    cam = Camera((0.0, -0.6, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    rng = np.random.default_rng(3)
    pos = ball((0, 0, 0), 0.1, dp) + rng.normal(0, 0.15 * dp, (1, 3)).astype(np.float32)
    res = render(ctx, pos, cam, smoothing=smoothing)
    assert np.array_equal(res.smoothed_depth > 0, res.depth > 0)

    def roughness(d):
        inner = (
            (d[1:-1, 1:-1] > 0)
            & (d[:-2, 1:-1] > 0)
            & (d[2:, 1:-1] > 0)
            & (d[1:-1, :-2] > 0)
            & (d[1:-1, 2:] > 0)
        )
        lap = d[:-2, 1:-1] + d[2:, 1:-1] + d[1:-1, :-2] + d[1:-1, 2:] - 4 * d[1:-1, 1:-1]
        return np.abs(lap[inner]).mean()

    assert roughness(res.smoothed_depth) < 0.6 * roughness(res.depth)


def test_no_nan_and_no_empty_frames(ctx):
    dp = 0.02
    box_lo, box_hi = np.zeros(3), np.ones(3) * 0.6
    cam = auto_camera(box_lo, box_hi, 320 / 240)
    pos = ball((0.3, 0.3, 0.2), 0.15, dp)
    pos[::97] = np.nan  # dropped, never drawn
    res = render(ctx, pos, cam, dp)
    for buf in (res.depth, res.smoothed_depth, res.thickness, res.frag_depth):
        assert np.isfinite(buf).all()
    assert res.image.shape == (240, 320, 3) and res.image.dtype == np.uint8
    assert res.image.std() > 5  # not a blank image
    assert np.count_nonzero(res.depth) > 500
    empty = render(ctx, np.zeros((0, 3), np.float32), cam)
    assert np.count_nonzero(empty.depth) == 0 and empty.image.std() > 1  # sky gradient
    from vesph.render.renderer import Renderer

    with Renderer(RenderSettings(width=32, height=24), ctx=ctx) as r:  # not a silent image
        with pytest.raises(VesphError, match="spacing must be positive"):
            r.render(pos, cam, 0.75 * dp, -dp)


def test_auto_camera_keeps_the_box_in_view():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 0.5])
    cam = auto_camera(lo, hi, 16 / 9, fov=40, fill=0.9)
    view, proj = cam.view(), cam.projection(16 / 9)
    corners = np.c_[box_corners(lo, hi), np.ones(8)] @ (proj @ view).T
    ndc = corners[:, :3] / corners[:, 3:]
    assert np.all(np.abs(ndc[:, :2]) <= 0.9 + 1e-9) and np.all(np.abs(ndc[:, 2]) < 1)
    assert np.isclose(np.abs(ndc[:, :2]).max(), 0.9)  # as close as fits
    assert cam.position[2] > hi[2]  # raised
    assert cam.position[1] < lo[1]  # in front (the -y side)


def test_settings_are_validated():
    with pytest.raises(VesphError, match="smoothing"):
        RenderSettings(smoothing="blur")
    with pytest.raises(VesphError, match="fov"):
        RenderSettings(fov=0)
    with pytest.raises(TypeError, match="colour"):
        RenderSettings().updated(colour=(1, 0, 0))
    # A camera at NaN or infinity drew the sky alone, silently.
    with pytest.raises(VesphError, match="camera_pos must be three finite numbers"):
        RenderSettings(camera_pos=(math.nan, 0.0, 0.0))
    with pytest.raises(VesphError, match="camera_target must be three finite numbers"):
        RenderSettings(camera_target=(0.0, math.inf, 0.0))
    with pytest.raises(VesphError, match="must be finite"):
        Camera((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    # Two numbers for a colour failed deep in moderngl ("pack expected 3 items").
    with pytest.raises(VesphError, match="fluid_color must be three numbers"):
        RenderSettings(fluid_color=(1.0, 0.0))
    with pytest.raises(VesphError, match="absorption"):
        RenderSettings(absorption=(1.0, 2.0))


def make_run(tmp_path, n_frames=3, fmt="vtp"):
    run = tmp_path / "run"
    (run / "frames").mkdir(parents=True)
    dp = 0.02
    base = ball((0.3, 0.3, 0.3), 0.15, dp)
    frames = []
    for i in range(n_frames):
        f = f"frames/fluid_{i:06d}.{fmt}"
        pos = base - np.float32([0, 0, 0.05 * i])
        write_frame(run / f, pos, {"velocity": np.zeros_like(pos), "id": np.arange(len(pos))})
        frames.append({"index": i, "time": 0.04 * i, "step": i, "file": f})
    write_json_atomic(
        run / "run.json",
        {
            "scene": {"name": "tiny drop"},
            "frames": frames,
            "boundary_file": None,
            "domain": {"min": [0, 0, 0], "max": [0.6, 0.6, 0.6], "walls": ["z-", "x-", "y+"]},
            "dp": dp,
            "h": 1.5 * dp,
            "fluid_count": len(base),
        },
    )
    return run


def test_render_run_writes_pngs_and_an_mp4(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg not installed (video output)")
    import imageio.v2 as imageio
    from vesph.render import render_run

    run = make_run(tmp_path)
    written = render_run(run, width=96, height=64, progress=False)
    names = [p.name for p in written]
    assert names == ["frame_000000.png", "frame_000001.png", "frame_000002.png", "tiny_drop.mp4"]
    assert all(p.parent == run / "render" and p.stat().st_size > 0 for p in written)
    png = imageio.imread(written[1])
    assert png.shape == (64, 96, 3) and png.std() > 5
    reader = imageio.get_reader(written[-1])
    assert reader.get_meta_data()["fps"] == pytest.approx(25)
    frame = reader.get_data(0)
    reader.close()
    assert frame.shape == (64, 96, 3)
    assert np.abs(frame.astype(int) - imageio.imread(written[0]).astype(int)).mean() < 12
    assert sorted(p.name for p in (run / "render").iterdir()) == sorted(names)


def test_render_removes_what_a_killed_render_left(tmp_path):
    # kill -9 in the middle of a PNG write leaves atomic_open's temporary file; the next
    # render of the folder deletes it (and only vesph's own temporaries).
    from vesph.render import render_run

    run = make_run(tmp_path, n_frames=1)
    (run / "render").mkdir()
    (run / "render/.frame_000003.png.k2j4h8_a.tmp").write_bytes(b"half")
    (run / "render/.notes.txt.abc.tmp").write_bytes(b"mine")
    render_run(run, width=48, height=32, progress=False, video=False)
    assert sorted(p.name for p in (run / "render").iterdir()) == [
        ".notes.txt.abc.tmp", "frame_000000.png"]


def test_render_of_a_shorter_run_removes_the_earlier_frames(tmp_path):
    # The run re-made with fewer frames: frame_000002.png of the first render must not stay
    # among the new images; a still, and files not named as vesph names them, are kept.
    from vesph.io import read_run
    from vesph.render import render_run

    run = make_run(tmp_path, n_frames=3)
    render_run(run, width=48, height=32, progress=False, video=False)
    (run / "render/notes.txt").write_text("mine")
    (run / "render/frame_1.png").write_bytes(b"mine")
    meta = read_run(run).meta
    write_json_atomic(run / "run.json", {**meta, "frames": meta["frames"][:2]})
    render_run(run, frame=0, width=48, height=32, progress=False)
    assert (run / "render/frame_000002.png").exists()
    render_run(run, width=48, height=32, progress=False, video=False)
    assert sorted(p.name for p in (run / "render").iterdir()) == [
        "frame_000000.png", "frame_000001.png", "frame_1.png", "notes.txt"]


def test_still_frame_and_cli(tmp_path, capsys):
    from vesph.render import add_render_arguments, run_render_cli

    run = make_run(tmp_path, fmt="ply")
    parser = add_render_arguments(argparse.ArgumentParser())
    args = parser.parse_args(
        [
            str(run),
            "--frame",
            "-1",
            "--width",
            "80",
            "--height",
            "60",
            "--out",
            str(tmp_path / "still"),
            "--camera-pos",
            "0.3,-1,0.6",
            "--fluid-color",
            "0.9,0.3,0.1",
            "--no-progress",
        ]
    )
    assert run_render_cli(args) == 0
    assert [p.name for p in (tmp_path / "still").iterdir()] == ["frame_000002.png"]
    assert "wrote 1 frame" in capsys.readouterr().out
    args = parser.parse_args([str(run), "--frame", "5", "--no-progress"])
    with pytest.raises(FrameError, match="no frame 5"):
        run_render_cli(args)
    # Through the vesph command: one line and a non-zero exit.
    from vesph.cli import main

    assert main(["render", str(run), "--frame", "5", "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "no frame 5" in err and err.count("\n") == 1
    with pytest.raises(SystemExit):
        parser.parse_args([str(run), "--camera-pos", "1,2"])
    # Negative coordinates are values, as --frame -1 is (argparse took "-1,-2,1" for an
    # option: "expected one argument").
    args = parser.parse_args([str(run), "--camera-pos", "-1,-2.5,1", "--camera-target",
                              "-.1,0,-1e-2", "--frame", "-1"])
    assert args.camera_pos == (-1.0, -2.5, 1.0) and args.camera_target == (-0.1, 0.0, -0.01)
    assert args.frame == -1


def test_missing_or_corrupt_frame_names_the_file(tmp_path):
    from vesph.render import render_run

    run = make_run(tmp_path, n_frames=4)
    missing = run / "frames/fluid_000001.vtp"
    missing.unlink()
    video = importlib.util.find_spec("imageio_ffmpeg") is not None
    with pytest.raises(FrameError, match=r"fluid_000001\.vtp: frame file not found"):
        render_run(run, width=64, height=48, progress=False, video=video)
    assert not any(p.suffix == ".mp4" for p in (run / "render").iterdir())  # no partial video
    corrupt = run / "frames/fluid_000002.vtp"
    corrupt.write_bytes(corrupt.read_bytes()[:300])
    with pytest.raises(FrameError, match=r"fluid_000002\.vtp"):
        render_run(run, frame=2, width=64, height=48, progress=False)


def test_interrupted_render_leaves_whole_images(tmp_path, monkeypatch):
    # Ctrl-C while a PNG is written: the image of the earlier render stays as it was (PIL
    # truncated it in place), and no temporary file is left.
    from PIL import Image
    from vesph.render import render_run

    run = make_run(tmp_path, n_frames=2)
    render_run(run, width=48, height=32, progress=False, video=False)
    before = {p.name: p.read_bytes() for p in (run / "render").iterdir()}
    save_png = Image.SAVE["PNG"]

    def interrupted(im, fp, filename, *rest):
        fp.write(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setitem(Image.SAVE, "PNG", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render_run(run, width=64, height=48, progress=False, video=False)
    monkeypatch.setitem(Image.SAVE, "PNG", save_png)
    assert {p.name: p.read_bytes() for p in (run / "render").iterdir()} == before


def test_surface_mesh_of_a_ball(tmp_path):
    pytest.importorskip("pysplashsurf", reason="pysplashsurf not installed (optional)")
    from vesph.mesh import mesh_run, reconstruct_surface

    dp, radius = 0.01, 0.1
    v, n, t = reconstruct_surface(ball((0, 0, 0), radius, dp), dp)
    r = np.linalg.norm(v, axis=1)
    assert len(t) > 1000 and t.max() < len(v)
    assert r.mean() == pytest.approx(radius, rel=0.06)  # the surface hugs the particles
    assert np.mean(np.sum(n * v, axis=1) / r > 0.9) > 0.95  # normals point outwards
    run = make_run(tmp_path, n_frames=2)
    written = mesh_run(run, frame=1, progress=False)
    assert [p.name for p in written] == ["surface_000001.ply"]
    header = written[0].read_bytes().split(b"end_header")[0]
    assert b"element face" in header and b"property float nx" in header


def test_mesh_of_a_shorter_run_removes_the_earlier_meshes(tmp_path):
    pytest.importorskip("pysplashsurf", reason="pysplashsurf not installed (optional)")
    from vesph.errors import VesphError
    from vesph.io import read_run
    from vesph.mesh import mesh_run

    run = make_run(tmp_path, n_frames=3)
    mesh_run(run, progress=False)
    (run / "mesh/surface_1.ply").write_bytes(b"mine")
    meta = read_run(run).meta
    write_json_atomic(run / "run.json", {**meta, "frames": meta["frames"][:2]})
    mesh_run(run, frame=0, progress=False)  # a single frame keeps the others
    assert (run / "mesh/surface_000002.ply").exists()
    mesh_run(run, progress=False)
    assert sorted(p.name for p in (run / "mesh").iterdir()) == [
        "surface_000000.ply", "surface_000001.ply", "surface_1.ply"]
    with pytest.raises(VesphError, match="not writable"):  # --out a file
        mesh_run(run, out_dir=run / "run.json", progress=False)


def test_spread_lattice_renders_without_stripes(ctx):
    # A gel keeps its lattice; where it spreads, its columns move apart (here 1.3 dp in x)
    # and rays from a raised camera thread the gaps between them. The thickness across the
    # slab must stay smooth, not drop to a fraction between columns, and the surface must
    # have no slits (the stripes of the README pictures drawn with spheres of 0.55 dp:
    # thickness p5/p95 0.04/0.25 m and holes in the depth on this slab).
    dp = 0.01
    gx = (np.arange(-10, 10) + 0.5) * dp * 1.3
    g = (np.arange(-10, 10) + 0.5) * dp
    pos = np.stack(np.meshgrid(gx, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    cam = Camera((0.0, -0.8, 0.15), (0.0, 0.0, 0.0), fov=30, near=0.1, far=10)
    res = render(ctx, pos.astype(np.float32), cam)
    core = (slice(90, 150), slice(110, 210))  # inside the slab's silhouette
    assert np.all(res.depth[core] > 0)
    lo, hi = np.percentile(res.thickness[core], [5, 95])
    assert lo > 0.5 * hi, (lo, hi)
    face = res.smoothed_depth[core]
    assert face.max() - face.min() < 3 * dp


def test_the_scene_pass_is_kept_while_the_camera_stays(ctx):
    # The sky and box are drawn once for the frames of one camera; a new camera, box or
    # settings draw them anew: each image is that of a fresh renderer.
    from vesph.render.renderer import Renderer

    dp = 0.02
    cams = [auto_camera(np.zeros(3), np.full(3, 0.6), 4 / 3, azimuth=a) for a in (-35, 20)]
    pos = ball((0.3, 0.3, 0.2), 0.1, dp)
    box = (np.zeros(3), np.full(3, 0.6), ["z-", "x-", "y+"])
    other = (np.zeros(3), np.full(3, 0.6), ["z-", "x+", "y-"])

    def fresh(cam, box, **changes):
        with Renderer(RenderSettings(width=160, height=120, **changes), ctx=ctx) as f:
            f.set_box(*box)
            return f.render(pos, cam, 0.75 * dp, dp).image

    with Renderer(RenderSettings(width=160, height=120), ctx=ctx) as r:
        r.set_box(*box)
        for cam in cams + cams:
            assert np.array_equal(r.render(pos, cam, 0.75 * dp, dp).image, fresh(cam, box))
        r.set_box(*other)
        assert np.array_equal(r.render(pos, cams[1], 0.75 * dp, dp).image,
                              fresh(cams[1], other))
        r.settings.wall_color = (0.2, 0.3, 0.2)
        assert np.array_equal(r.render(pos, cams[1], 0.75 * dp, dp).image,
                              fresh(cams[1], other, wall_color=(0.2, 0.3, 0.2)))


# --------------------------------------------------------------------------- obstacles


def shell(center, radius, dp, layers=3):
    """An obstacle as vesph builds one: the lattice points inside a sphere within
    ``layers`` spacings of its surface (the deeper ones left out)."""
    p = ball((0, 0, 0), radius, dp)
    return (p[np.linalg.norm(p, axis=1) > radius - layers * dp] + center).astype(np.float32)


def render_with(ctx, positions, camera, obstacles=None, dp=0.01, **settings):
    from vesph.render.renderer import Renderer

    s = RenderSettings(**{"width": 320, "height": 240, **settings})
    with Renderer(s, ctx=ctx) as r:
        r.set_obstacles(obstacles, s.obstacle_radius_factor * dp)
        return r.render(positions, camera, s.radius_factor * dp, dp, buffers=True)


RED = {"obstacle_color": (1.0, 0.0, 0.0)}


def red_pixels(image):
    img = image.astype(int)
    return (img[..., 0] > img[..., 1] + 60) & (img[..., 0] > img[..., 2] + 60)


def pixel_radius(shape):
    """Distance of every pixel centre from the image centre, pixels."""
    ys, xs = np.indices(shape)
    return np.hypot(xs + 0.5 - shape[1] / 2, ys + 0.5 - shape[0] / 2)


def test_obstacle_is_an_opaque_solid_where_it_projects(ctx):
    dp, radius, dist = 0.01, 0.1, 1.0
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    res = render_with(ctx, np.zeros((0, 3), np.float32), cam, shell((0, 0, 0), radius, dp),
                      **RED)
    red = red_pixels(res.image)
    r_px = projected_radius_px(radius, dist, 40, 240)
    assert np.count_nonzero(red) == pytest.approx(math.pi * r_px**2, rel=0.12)
    # Red inside the ball's outline and nowhere else (sky, floor: not obstacle-coloured).
    rad = pixel_radius(red.shape)
    px_per_dp = r_px / radius * dp
    assert red[rad < r_px - px_per_dp].all()
    assert not red[rad > r_px + px_per_dp].any()
    # A solid surface: the front of the ball, not the spheres of its shell, one depth
    # per pixel with no holes to the far side of the (hollow) shell.
    depth = res.obstacle_depth
    core = rad < 0.7 * r_px
    front = dist - np.sqrt(np.maximum(radius**2 - (rad * radius / r_px) ** 2, 0.0))
    assert np.abs(depth[core] - front[core]).max() < 1.5 * dp
    assert np.count_nonzero(depth) == np.count_nonzero(red)
    # Lit: brighter towards the light (up, towards the camera, to the left).
    g = res.image[..., 0].astype(int)
    assert g[120 - int(0.5 * r_px), 160] > g[120 + int(0.5 * r_px), 160] + 20


def test_obstacle_and_fluid_hide_what_lies_behind_them(ctx):
    dp, dist = 0.01, 1.0
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    obstacle = shell((0, 0, 0), 0.1, dp)
    opaque = {"fluid_color": (0.0, 0.0, 1.0), "absorption": (1e4, 1e4, 1e4), "specular": 0.0,
              "fresnel_f0": 0.0, **RED}

    def blue(im):  # the opaque blue fluid (the sky is blue too, but not this blue)
        return (im[..., 2] > 150) & (im[..., 0] < 60) & (im[..., 1] < 60)

    # A fluid blob in front: fluid-coloured, the fluid's depth.
    near = ball((0, -0.2, 0), 0.04, dp)
    res = render_with(ctx, near, cam, obstacle, **opaque)
    assert blue(res.image)[120, 160] and not red_pixels(res.image)[120, 160]
    assert res.depth[120, 160] == pytest.approx(dist - 0.24, abs=1.5 * dp)
    assert red_pixels(res.image)[120, 135]  # the ball beside the blob (33 px, 17 px)
    # The same blob behind the ball: hidden by it, not in the fluid's buffers there.
    far = ball((0, 0.2, 0), 0.04, dp)
    res = render_with(ctx, far, cam, obstacle, **opaque)
    assert red_pixels(res.image)[120, 160] and not blue(res.image).any()
    assert res.depth[120, 160] == 0.0 and res.thickness[120, 160] == 0.0
    # A big blob behind the ball, seen around it: fluid beside the ball, ball over it.
    big = ball((0, 0.45, 0), 0.3, dp)
    big = big[np.abs(big[:, 1] - 0.45) < 0.1]  # a 0.2 m thick slab of it
    res = render_with(ctx, big, cam, obstacle, **opaque)
    assert blue(res.image)[120, 110] and red_pixels(res.image)[120, 160]


def test_fluid_thickness_stops_at_an_obstacle(ctx):
    # A fluid slab before the ball and a thick one behind it: where the ball is, the
    # fluid's thickness is the front slab's, not both; beside it, both.
    dp, dist = 0.01, 1.0
    c, s = math.cos(0.5), math.sin(0.5)  # rotated: no ray threads the lattice's columns
    rot = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    slab = ball((0, 0, 0), 0.3, dp)
    front = slab[np.abs(slab[:, 1]) < 0.02] @ rot.T + [0, -0.2, 0]
    back = slab[np.abs(slab[:, 1]) < 0.1] @ rot.T + [0, 0.3, 0]
    pos = np.concatenate([front, back]).astype(np.float32)
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    with_ball = render_with(ctx, pos, cam, shell((0, 0, 0), 0.1, dp))
    alone = render_with(ctx, pos, cam)
    core = (slice(112, 129), slice(152, 169))
    assert with_ball.thickness[core].mean() == pytest.approx(0.04, rel=0.2)
    assert alone.thickness[core].mean() == pytest.approx(0.24, rel=0.2)
    beside = (slice(112, 129), slice(40, 57))
    assert np.allclose(with_ball.thickness[beside], alone.thickness[beside])
    # The ball seen through the front slab (the default orange through blue), and what
    # lies behind the ball not at all: the picture of the front slab alone before it.
    assert with_ball.depth[120, 160] > 0
    r, g, b = with_ball.image[120, 160].astype(int)
    assert r > b + 30 and alone.image[120, 160, 2] > alone.image[120, 160, 0] + 30
    front_only = render_with(ctx, front.astype(np.float32), cam, shell((0, 0, 0), 0.1, dp))
    diff = with_ball.image[core].astype(int) - front_only.image[core].astype(int)
    assert np.abs(diff).max() <= 2


def test_fluid_behind_an_obstacle_does_not_refract_it(ctx):
    # Refraction shifts the scene seen through the fluid; an obstacle in front of the
    # fluid is not part of what lies behind it, so no obstacle colour in the fluid beside
    # the obstacle (the ring of it the shift drew there).
    dp, dist = 0.01, 1.0
    cam = Camera((0.0, -dist, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
    c, s = math.cos(0.5), math.sin(0.5)
    slab = ball((0, 0, 0), 0.3, dp)
    slab = slab[np.abs(slab[:, 1]) < 0.03] @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]]).T
    rng = np.random.default_rng(1)  # a rough surface, so its normals shift the background
    slab = (slab + [0, 0.3, 0] + rng.normal(0, 0.3 * dp, slab.shape)).astype(np.float32)
    res = render_with(ctx, slab, cam, shell((0, -0.3, 0), 0.05, dp), refraction=0.08,
                      absorption=(1.0, 1.0, 1.0), **RED)
    r_px = projected_radius_px(0.05 + 0.25 * dp, 0.7, 40, 240)  # spheres of 0.75 dp
    rad = pixel_radius(res.image.shape[:2])
    assert red_pixels(res.image)[rad < r_px - 2].all()
    beside = (rad > r_px + 3) & (rad < r_px + 25)
    assert np.all(res.depth[beside] > 0)  # fluid all around the ball
    assert not red_pixels(res.image)[beside].any()
    # The ball's colour where the fluid lies behind it: the fluid's colour beside it.
    img = res.image.astype(int)
    assert np.abs(img[beside].mean(axis=0) - img[rad > r_px + 25][:50].mean(axis=0)).max() < 60


def test_no_obstacles_render_as_before(ctx):
    # No obstacles, set or cleared, and particles that are all outside (the walls') are
    # the same image, bit for bit, as a renderer never given any.
    from vesph.render.renderer import Renderer

    dp = 0.02
    lo, hi = np.zeros(3), np.full(3, 0.6)
    cam = auto_camera(lo, hi, 320 / 240)
    pos = ball((0.3, 0.3, 0.2), 0.15, dp)
    s = RenderSettings(width=320, height=240)
    with Renderer(s, ctx=ctx) as r:
        r.set_box(lo, hi, ["z-", "x-", "y+"])
        plain = r.render(pos, cam, 0.75 * dp, dp).image
        r.set_obstacles(np.zeros((0, 3)), 0.6 * dp)
        assert np.array_equal(r.render(pos, cam, 0.75 * dp, dp).image, plain)
        r.set_obstacles(shell((0.3, 0.3, 0.3), 0.1, dp), 0.6 * dp)
        assert not np.array_equal(r.render(pos, cam, 0.75 * dp, dp).image, plain)
        r.set_obstacles(None)
        assert np.array_equal(r.render(pos, cam, 0.75 * dp, dp).image, plain)


def test_obstacle_depth_follows_the_camera(ctx):
    # The obstacles' depth is made with the scene pass: kept for the frames of one camera,
    # made anew for a new camera, new obstacles or settings (the images of a fresh renderer).
    from vesph.render.renderer import Renderer

    dp = 0.01
    obstacle = shell((0, 0, 0), 0.1, dp)
    cams = [Camera((x, -1.0, 0.0), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
            for x in (0.0, 0.5)]
    pos = ball((0, -0.2, 0), 0.04, dp)
    s = RenderSettings(width=160, height=120)

    def fresh(cam, solid, **changes):
        with Renderer(RenderSettings(width=160, height=120, **changes), ctx=ctx) as f:
            f.set_obstacles(solid, 0.6 * dp)
            return f.render(pos, cam, 0.75 * dp, dp).image

    with Renderer(s, ctx=ctx) as r:
        r.set_obstacles(obstacle, 0.6 * dp)
        images = [r.render(pos, cam, 0.75 * dp, dp).image for cam in cams + cams]
        for cam, image in zip(cams + cams, images):
            assert np.array_equal(image, fresh(cam, obstacle))
        assert not np.array_equal(images[0], images[1])
        moved = obstacle + np.float32(0.05)
        r.set_obstacles(moved, 0.6 * dp)  # the camera of the last frame, cams[1]
        assert np.array_equal(r.render(pos, cams[1], 0.75 * dp, dp).image,
                              fresh(cams[1], moved))
        r.settings.obstacle_color = (0.1, 0.9, 0.1)
        assert np.array_equal(r.render(pos, cams[1], 0.75 * dp, dp).image,
                              fresh(cams[1], moved, obstacle_color=(0.1, 0.9, 0.1)))

def test_two_renderers_with_obstacles_do_not_disturb_each_other():
    """Renderers of their own contexts, one made and released between another's frames:
    each draws in its own context (the obstacles' passes drew 820-4843 of 14,400 pixels
    wrong after another context had been current)."""
    from vesph.render.renderer import Renderer

    dp = 0.02
    obstacle = shell((0.0, 0.0, 0.0), 0.15, dp)
    pos = ball((0.0, -0.2, 0.1), 0.08, dp)
    cams = [Camera((x, -1.0, 0.4), (0.0, 0.0, 0.0), fov=40, near=0.1, far=10)
            for x in (0.0, 0.6)]
    s = RenderSettings(width=160, height=90)

    def fresh(cam, radius):
        with Renderer(s) as f:
            f.set_obstacles(obstacle, 0.75 * dp)
            return f.render(pos, cam, radius, dp).image

    expected = fresh(cams[1], 0.9 * dp)
    r = Renderer(s)
    try:
        r.set_obstacles(obstacle, 0.75 * dp)
        r.render(pos, cams[1], 0.6 * dp, dp)
        fresh(cams[0], 0.6 * dp)  # another context made current, then released
        assert np.array_equal(r.render(pos, cams[1], 0.9 * dp, dp).image, expected)
    finally:
        r.release()


def make_obstacle_run(tmp_path, boundary="all", fmt="vtp"):
    """A run with a drop at the left and a ball obstacle at the right of the 0.6 m box.
    boundary: "all" (walls and ball), "walls" (the wall particles alone), "missing" (named
    in run.json, not on disk) or None (output.boundary = false)."""
    run = tmp_path / f"run_{boundary}_{fmt}"
    (run / "frames").mkdir(parents=True)
    dp = 0.02
    drop = ball((0.15, 0.3, 0.4), 0.08, dp)
    write_frame(run / f"frames/fluid_000000.{fmt}", drop, {"id": np.arange(len(drop))}, fmt)
    g = (np.arange(-3, 33) + 0.5) * dp  # three layers of wall particles beyond the box
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    outside = ((lattice < 0) | (lattice > 0.6)).any(axis=1)
    walls = lattice[outside & (lattice[:, 2] < 0.6)]
    parts = {"all": [walls, shell((0.42, 0.3, 0.2), 0.12, dp)], "walls": [walls]}
    if boundary in parts:
        pos = np.concatenate(parts[boundary]).astype(np.float32)
        write_frame(run / f"frames/boundary.{fmt}", pos, {"id": np.arange(len(pos))}, fmt)
    write_json_atomic(run / "run.json", {
        "scene": {"name": "ball"},
        "frames": [{"index": 0, "time": 0.0, "step": 0, "file": f"frames/fluid_000000.{fmt}"}],
        "boundary_file": None if boundary is None else f"frames/boundary.{fmt}",
        "domain": {"min": [0, 0, 0], "max": [0.6, 0.6, 0.6],
                   "walls": ["z-", "x-", "x+", "y-", "y+"]},
        "dp": dp, "h": 1.5 * dp, "fluid_count": len(drop),
    })
    return run


@pytest.mark.parametrize("fmt", ["vtp", "ply"])
def test_render_run_draws_the_obstacles(tmp_path, fmt):
    from PIL import Image
    from vesph.render import render_run

    def still(run, **kw):
        out = tmp_path / f"{run.name}_render"
        (png,) = render_run(run, out_dir=out, frame=0, width=160, height=120, progress=False,
                            camera_pos=(0.3, -1.2, 0.3), camera_target=(0.3, 0.3, 0.3),
                            obstacle_color=(1.0, 0.0, 0.0), **kw)
        return np.asarray(Image.open(png))

    image = still(make_obstacle_run(tmp_path, "all", fmt))
    red = red_pixels(image)
    # Where the ball (centre 0.42, 0.3, 0.2, radius 0.12) projects: a disk right of and
    # below the image centre, about 2 * 0.12 / 1.5 m of the view's 2 tan(20 deg) high.
    cam = Camera((0.3, -1.2, 0.3), (0.3, 0.3, 0.3), fov=40)
    view, proj = cam.view(), cam.projection(160 / 120)
    clip = proj @ view @ np.array([0.42, 0.3, 0.2, 1.0])
    cx, cy = (clip[0] / clip[3] + 1) * 80, (1 - clip[1] / clip[3]) * 60
    r_px = projected_radius_px(0.12, 1.5, 40, 120)
    ys, xs = np.nonzero(red)
    assert np.count_nonzero(red) == pytest.approx(math.pi * r_px**2, rel=0.2)
    assert abs(xs.mean() + 0.5 - cx) < 1.5 and abs(ys.mean() + 0.5 - cy) < 1.5
    assert np.hypot(xs + 0.5 - cx, ys + 0.5 - cy).max() < r_px + 2
    # Without the ball: no red, and the wall particles (outside the box) are not drawn:
    # the image of a run that wrote no boundary file, bit for bit.
    none = still(make_obstacle_run(tmp_path, None, fmt))
    assert not red_pixels(none).any()
    assert np.array_equal(still(make_obstacle_run(tmp_path, "walls", fmt)), none)
    # A boundary file named but gone: a warning, and the fluid is drawn all the same.
    with pytest.warns(UserWarning, match=r"boundary\.\w+: boundary file not found"):
        missing = still(make_obstacle_run(tmp_path, "missing", fmt))
    assert np.array_equal(missing, none)


def test_obstacle_settings_and_cli(tmp_path):
    from vesph.render import add_render_arguments, render_particles, run_render_cli

    with pytest.raises(VesphError, match="obstacle_color must be three numbers in 0..1"):
        RenderSettings(obstacle_color=(1.0, 0.0, 2.0))
    with pytest.raises(VesphError, match="obstacle_radius_factor must be positive"):
        RenderSettings(obstacle_radius_factor=0.0)
    run = make_obstacle_run(tmp_path)
    parser = add_render_arguments(argparse.ArgumentParser())
    args = parser.parse_args([str(run), "--frame", "0", "--width", "80", "--height", "60",
                              "--obstacle-color", "0.1,0.2,0.9", "--no-progress"])
    assert args.obstacle_color == (0.1, 0.2, 0.9)
    assert run_render_cli(args) == 0
    from PIL import Image

    img = np.asarray(Image.open(run / "render/frame_000000.png")).astype(int)
    assert np.count_nonzero(img[..., 2] > img[..., 0] + 80) > 50  # the blue ball
    # From Python: render_particles(obstacles=...) frames and draws them too.
    image = render_particles(ball((0, 0, 0.3), 0.05, 0.01), dp=0.01, width=96, height=64,
                             obstacles=shell((0, 0, 0.1), 0.1, 0.01), **RED)
    assert red_pixels(image).sum() > 200
