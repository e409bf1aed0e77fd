"""The moderngl renderer (llvmpipe, offscreen EGL): geometry against cv2.projectPoints through
the real lens, radiance and shadow ratio interpolation, MSAA, depth, culling, clipping."""

import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest
from matplotlib.path import Path

from ar_relight.core.errors import InputError, ShapeError
from ar_relight.render.shadow_plane import PLANE_STEP

W, H = 640, 480
K = np.array([[604.2, 0.0, 322.6], [0.0, 602.8, 236.9], [0.0, 0.0, 1.0]])
# Off-centre principal point for the undistorted renderers: 28 px right, 19 px up.
K_OFF = np.array([[604.2, 0.0, 347.5], [0.0, 602.8, 220.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.214, 0.082, 0.0007, -0.0005, 0.0])
BOARD = np.array([[0, 0, 0], [0.28, 0, 0], [0.28, -0.20, 0], [0, -0.20, 0]], np.float32)
# BOARD runs clockwise seen from above (+Z: x right, y up): these faces are counter-clockwise.
QUAD = np.array([[0, 2, 1], [0, 3, 2]])

_live = []


def make(*args, **kw):
    from ar_relight.render import Renderer

    r = Renderer(*args, debug=True, **kw)
    _live.append(r)
    return r


@pytest.fixture(autouse=True)
def no_gl_error():
    """Every renderer's context is error-free after each test (and render checks it too)."""
    yield
    for r in _live:
        if r.context is not None:
            with r.context:  # glGetError asks the current context
                assert r.context.error == "GL_NO_ERROR"


@pytest.fixture(scope="module")
def lens():
    """Off-centre principal point and real distortion, 4x MSAA."""
    r = make(W, H, K, DIST, samples=4)
    yield r
    r.release()


@pytest.fixture(scope="module")
def pinhole():
    """No distortion (canvas = frame), off-centre principal point, 4x MSAA."""
    r = make(W, H, K_OFF, None, samples=4)
    yield r
    r.release()


@pytest.fixture(scope="module")
def aliased():
    """No distortion, off-centre principal point, no multisampling."""
    r = make(W, H, K_OFF, None, samples=0)
    yield r
    r.release()


def look_at(eye, target):
    """T_cam_world of an OpenCV camera at ``eye`` looking at ``target``, image rows level."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


# About 0.5 m from the board centre, 37° above the table, a little to the side.
POSE = look_at([0.20, -0.50, 0.30], [0.14, -0.10, 0.0])


def project(X, T, Kc=K, dist=DIST):
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(X, float).reshape(-1, 1, 3), rvec, T[:3, 3], Kc,
                              np.zeros(5) if dist is None else dist)
    return px.reshape(-1, 2)


def image_outline(polygon, T, Kc=K, dist=DIST, n=100):
    """The image of a world polygon's outline, each edge sampled n times (lenses bend it)."""
    polygon = np.asarray(polygon, float)
    t = np.linspace(0, 1, n + 1)[:-1, None]
    edges = [a + t * (b - a) for a, b in zip(polygon, np.roll(polygon, -1, 0), strict=True)]
    return project(np.concatenate(edges), T, Kc, dist)


def inside(polygon_px):
    """(H, W) mask of the pixel centres inside an image polygon."""
    gx, gy = pixel_grid()
    return Path(polygon_px).contains_points(np.c_[gx, gy]).reshape(H, W)


def plane_hits(T, Kc, us, vs, z0=0.0):
    """World points where the rays through pinhole pixels (us, vs) meet the plane z = z0."""
    R, t = T[:3, :3], T[:3, 3]
    centre = -R.T @ t
    d = np.c_[us, vs, np.ones(len(us))] @ np.linalg.inv(Kc).T @ R  # R^T (K^-1 p), rows
    s = (z0 - centre[2]) / d[:, 2]
    return centre + s[:, None] * d


def pixel_grid():
    gy, gx = np.mgrid[0:H, 0:W]
    return gx.ravel().astype(float), gy.ravel().astype(float)


def test_importing_render_does_not_import_moderngl():
    code = ("import sys, ar_relight.render; "
            "print(sorted(m for m in ('moderngl', 'glcontext') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_pixel_centres_and_row_order_are_opencv_s(aliased):
    # A fronto-parallel rectangle whose projected edges sit at u = 100.3, 200.7 and
    # v = 50.3, 150.7 with an off-centre principal point. Without MSAA a pixel is covered
    # exactly when its centre is inside, so columns 101..200 and rows 51..150 must be on and
    # no other: half a pixel of offset or a row flip (v → H − 1 − v) fails by whole rows.
    z = 0.6
    u, v = np.array([100.3, 200.7]), np.array([50.3, 150.7])
    x, y = (u - K_OFF[0, 2]) / K_OFF[0, 0] * z, (v - K_OFF[1, 2]) / K_OFF[1, 1] * z
    # World = camera frame here (T = I); CCW seen from the camera is clockwise in (x, y down).
    verts = np.array([[x[0], y[0], z], [x[0], y[1], z], [x[1], y[1], z], [x[1], y[0], z]])
    aliased.set_mesh(verts.astype(np.float32), [[0, 1, 2], [0, 2, 3]], closed=True)
    out = aliased.render(np.eye(4))
    want = np.zeros((H, W), np.float32)
    want[51:151, 101:201] = 1
    np.testing.assert_array_equal(out.alpha, want)
    assert out.bbox == (101, 51, 201, 151)


def test_board_outline_matches_projectpoints_through_the_lens(lens):
    lens.set_mesh(BOARD, QUAD, closed=False)
    lens.set_radiance(np.tile([0.3, 0.5, 0.7], (4, 1)))
    out = lens.render(POSE)
    # Reference: pixel centres inside the densely sampled (2 mm) outline's projection.
    ref = inside(image_outline(BOARD, POSE, n=140))
    mask = out.alpha >= 0.5
    iou = (mask & ref).sum() / (mask | ref).sum()
    # Mismatches can only be pixels whose centre lies within the edge-location error of the
    # outline (below): ~1400 px of outline × a fraction of them, over ~48,000 px of board.
    assert iou > 0.995, iou
    # The lens bends the straight edges by several pixels (sag from the corners' chord), so a
    # render that only moved the vertices, or none, could not pass the edge test below.
    corners = project(BOARD, POSE)
    mid = project(BOARD + 0.5 * (np.roll(BOARD, -1, 0) - BOARD), POSE)
    chord = 0.5 * (corners + np.roll(corners, -1, 0))
    assert np.linalg.norm(mid - chord, axis=1).max() > 2.0
    # Edge location: along the outline's image normal, where alpha crosses 0.5. 4x MSAA
    # quantises coverage to quarters and the bilinear warp blurs it symmetrically, which moves
    # the crossing by up to ~0.25 px (0.19 px max, 0.004 px mean measured); 0.35 px bounds
    # every edge point, and 0.05 px their mean (a half-pixel convention slip moves it 0.5).
    offsets = []
    for i in range(4):
        a, b = BOARD[i], BOARD[(i + 1) % 4]
        s = np.linspace(0.05, 0.95, 40)[:, None]
        p = project(a + s * (b - a), POSE)
        tangent = project(a + (s + 1e-3) * (b - a), POSE) - p
        normal = np.c_[tangent[:, 1], -tangent[:, 0]]
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        centre = project([[0.14, -0.10, 0.0]], POSE)[0]
        normal *= np.sign(((p - centre) * normal).sum(1))[:, None]  # outward
        steps = np.arange(-3, 3.001, 0.05)
        pts = p[:, None, :] + steps[None, :, None] * normal[:, None, :]
        prof = cv2.remap(out.alpha, pts[..., 0].astype(np.float32),
                         pts[..., 1].astype(np.float32), cv2.INTER_LINEAR)
        for row in prof:
            k = np.flatnonzero((row[:-1] >= 0.5) & (row[1:] < 0.5))
            assert len(k) == 1
            k = k[0]
            offsets.append(steps[k] + 0.05 * (row[k] - 0.5) / (row[k] - row[k + 1]))
    offsets = np.array(offsets)
    assert np.abs(offsets).max() < 0.35 and np.abs(offsets.mean()) < 0.05, offsets


def test_constant_radiance_comes_back_exactly_and_premultiplied(lens):
    lens.set_mesh(BOARD, QUAD, closed=False)
    c = np.array([0.3, 0.5, 0.7], np.float32)
    lens.set_radiance(np.tile(c, (4, 1)))
    out = lens.render(POSE)
    assert out.radiance.dtype == out.alpha.dtype == np.float32
    assert out.radiance.shape == (H, W, 3) and out.alpha.shape == (H, W)
    inside = out.alpha == 1
    assert inside.sum() > 40_000
    # Interpolating equal values, averaging 4 equal samples and the warp's weights (summing
    # to 1 within rounding) each cost an ulp or two: 4e-7 is ~6 ulps of 0.7.
    np.testing.assert_allclose(out.radiance[inside], np.broadcast_to(c, (inside.sum(), 3)),
                               rtol=0, atol=4e-7)
    # Premultiplied everywhere, edges included, and nothing outside.
    np.testing.assert_allclose(out.radiance, out.alpha[..., None] * c, rtol=0, atol=1e-6)
    assert 0 <= out.alpha.min() and out.alpha.max() <= 1


def test_radiance_is_interpolated_perspective_correctly(pinhole):
    # Radiance affine in world position on a board seen at 37°: each channel at a fully
    # covered pixel centre must be that function at the ray's hit point on the board. Screen-
    # space (affine) interpolation would be off by up to the amount checked at the end.
    def f(X):
        return np.c_[0.1 + 2.0 * X[:, 0], 0.05 - 3.0 * X[:, 1], 0.5 + X[:, 0] - X[:, 1]]

    pinhole.set_mesh(BOARD, QUAD, closed=False)
    pinhole.set_radiance(f(BOARD.astype(float)))
    out = pinhole.render(POSE)
    gx, gy = pixel_grid()
    inside = (out.alpha == 1).ravel()
    hits = plane_hits(POSE, K_OFF, gx[inside], gy[inside])
    got = out.radiance.reshape(-1, 3)[inside]
    # float32 attribute interpolation: a few ulps of values ~1 (2.2e-7 measured on llvmpipe);
    # 2e-6 allows a GPU's coarser interpolator, yet is 5000x below the affine error.
    err = np.abs(got - f(hits))
    assert err.max() < 2e-6, err.max()
    # Power of the test: in screen space the same values would differ by > 1e-2 somewhere.
    uv = project(BOARD, POSE, K_OFF, None)
    tri = uv[QUAD[0]]  # the triangle (0, 2, 1)
    lam = np.linalg.solve(np.c_[tri, np.ones(3)].T, np.c_[gx[inside], gy[inside],
                                                          np.ones(inside.sum())].T).T
    in_tri = np.all(lam > 0, axis=1)
    affine = lam[in_tri] @ f(BOARD[QUAD[0]].astype(float))
    assert np.abs(affine - f(hits[in_tri])).max() > 1e-2


def test_msaa_gives_fractional_edges_and_no_msaa_binary(pinhole, aliased):
    for r in (pinhole, aliased):
        r.set_mesh(BOARD, QUAD, closed=False)
        r.set_radiance(np.ones((4, 3)))
    a4, a0 = pinhole.render(POSE).alpha, aliased.render(POSE).alpha
    edge = (a4 > 0) & (a4 < 1)
    assert edge.sum() > 500  # the ~1400 px outline
    assert set(np.unique(a4[edge])) <= {0.25, 0.5, 0.75}  # 4 samples, resolved
    assert set(np.unique(a0)) == {0.0, 1.0}
    # Same geometry: the coverage sums (areas) agree to well under the outline's length.
    assert abs(a4.sum() - a0.sum()) < 0.1 * edge.sum()
    one = make(W, H, K_OFF, None, samples=1)
    one.set_mesh(BOARD, QUAD, closed=False)
    np.testing.assert_array_equal(one.render(POSE).alpha, a0)
    one.release()


def test_grid_samples_edges_against_a_fine_reference():
    """9 samples (a 3x3 grid at three times the resolution, box-filtered on the GPU) against
    64 (one sample at 8x the resolution, box-filtered), on the board's straight edges seen
    from several sides: a pixel's coverage error falls at least as 1/√N does for N
    independent samples (a stratified grid does better), so to at most a third of one
    sample's; and it stays below 4x GL multisampling's."""
    w, h, f = 200, 150, 8
    k = K_OFF.copy()
    k[:2] /= 3.2

    def alpha(scale, samples, pose):
        ks = k.copy()
        ks[:2] *= scale
        ks[:2, 2] += (scale - 1) / 2
        r = make(w * scale, h * scale, ks, None, samples=samples)
        r.set_mesh(BOARD, QUAD, closed=False)
        r.set_radiance(np.ones((4, 3)))
        a = r.render(pose).alpha
        r.release()
        return a.reshape(h, scale, w, scale).mean(axis=(1, 3))

    for az in (0.0, 0.3, 0.8):  # the edges square to the image's axes, then turned
        pose = look_at([0.14 + 0.45 * np.sin(az), -0.10 - 0.45 * np.cos(az), 0.30],
                       [0.14, -0.10, 0.0])
        ref = alpha(f, 0, pose)
        edge = (ref > 0) & (ref < 1)
        assert edge.sum() > 200
        err = {n: np.abs(alpha(1, n, pose) - ref)[edge].mean() for n in (0, 4, 9)}
        assert err[9] <= err[0] / 3 and err[9] < err[4], (az, err)


def test_nearer_triangle_hides_farther_one_in_either_order(lens):
    # Two overlapping triangles, one 2 cm above the table, one on it: the camera looks down,
    # so the upper one is nearer; its colour must win wherever they overlap.
    up = np.array([[0.0, 0.0, 0.02], [0.2, 0.0, 0.02], [0.1, -0.15, 0.02]])
    low = np.array([[0.05, 0.02, 0.0], [0.25, 0.02, 0.0], [0.15, -0.16, 0.0]])
    rad = np.r_[np.tile([1.0, 0, 0], (3, 1)), np.tile([0, 0, 1.0], (3, 1))]
    outs = []
    for order in ([0, 1], [1, 0]):
        faces = np.array([[0, 1, 2], [3, 4, 5]])[order]
        lens.set_mesh(np.r_[up, low].astype(np.float32), faces, closed=False)
        lens.set_radiance(rad)
        outs.append(lens.render(POSE))
    np.testing.assert_array_equal(outs[0].radiance, outs[1].radiance)
    # Pure colours, up to the warp's rounding (1 ulp of 1.0 seen).
    rgb = outs[0].radiance
    red = np.all(np.abs(rgb - [1, 0, 0]) < 1e-6, axis=-1)
    blue = np.all(np.abs(rgb - [0, 0, 1]) < 1e-6, axis=-1)
    # Both visible; where both project, only red.
    assert red.sum() > 1000 and blue.sum() > 1000
    both = inside(image_outline(up, POSE)) & inside(image_outline(low, POSE))
    both = cv2.erode(both.astype(np.uint8), np.ones((3, 3))).astype(bool)  # off the edges
    assert both.sum() > 1000 and np.all(red[both])


def cube(lo, hi):
    """Closed box with a distinct radiance per face: 24 vertices, 12 outward CCW faces."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces, rad = [], [], []
    colours = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1.0]])
    for axis in range(3):
        for side, sign in ((0, -1), (1, 1)):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            quad = []
            for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):  # CCW about +axis in (u, v)
                p = np.where([False] * 3, 0, 0).astype(float)
                p[axis] = hi[axis] if side else lo[axis]
                p[u] = hi[u] if a else lo[u]
                p[v] = hi[v] if b else lo[v]
                quad.append(p)
            n = len(verts)
            verts += quad if sign > 0 else quad[::-1]
            faces += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
            rad += [colours[2 * axis + side]] * 4
    verts, faces = np.array(verts, np.float32), np.array(faces)
    centre = 0.5 * (lo + hi)
    tri = verts[faces].astype(float)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all((normals * (tri.mean(1) - centre)).sum(1) > 0)  # outward, as promised
    return verts, faces, np.array(rad)


def test_back_face_culling_keeps_closed_meshes_and_spares_open_ones(lens):
    verts, faces, rad = cube([0.10, -0.15, 0.0], [0.20, -0.05, 0.10])
    outs = {}
    for closed in (True, False):
        lens.set_mesh(verts, faces, closed)
        lens.set_radiance(rad)
        outs[closed] = lens.render(POSE)
    # Culling the back faces of an outward-CCW closed mesh changes nothing (the near faces
    # win the depth test anyway); culling the wrong side would show the far faces' colours.
    # Save for a sample lying exactly on a silhouette, which the rasteriser's tie rule may
    # give to the back face and not to its front neighbour (this pose has one): at most one
    # sample of a pixel's 4, spread by the lens warp's bilinear read over at most 4 pixels.
    a, b = outs[True], outs[False]
    tie = np.abs(a.alpha - b.alpha) > 0
    assert tie.sum() <= 4 and np.abs(a.alpha - b.alpha).max() <= 0.25 + 1e-6
    np.testing.assert_array_equal(a.radiance[~tie], b.radiance[~tie])
    lens.set_mesh(verts, faces[:, ::-1], closed=True)  # inside out
    lens.set_radiance(rad)
    wrong = lens.render(POSE)
    inside = outs[True].alpha == 1
    assert np.abs(wrong.radiance[inside] - outs[True].radiance[inside]).mean() > 0.3
    # A lone triangle seen from behind: drawn when open, culled when closed.
    back = BOARD[[0, 1, 2]]  # clockwise from above: its front faces the table
    lens.set_mesh(back, [[0, 1, 2]], closed=False)
    assert lens.render(POSE).alpha.sum() > 1000
    lens.set_mesh(back, [[0, 1, 2]], closed=True)
    out = lens.render(POSE)
    assert out.alpha.max() == 0 and out.bbox is None


def test_shadow_plane_ratio_is_interpolated_and_one_elsewhere(pinhole):
    pinhole.set_mesh(BOARD, QUAD, closed=False)
    pinhole.set_radiance(np.ones((4, 3)))
    plane = np.array([[-0.05, 0.05, 0], [0.30, 0.05, 0], [0.30, -0.25, 0], [-0.05, -0.25, 0]],
                     np.float32)

    def ratio(X):
        return 0.2 + 1.5 * (X[:, 0] + 0.05) - 0.5 * X[:, 1]

    pinhole.set_shadow_plane(plane, QUAD, ratio(plane.astype(float)))
    out = pinhole.render(POSE)
    assert out.shadow.shape == (H, W) and out.shadow.dtype == np.float32
    gx, gy = pixel_grid()
    on = inside(project(plane, POSE, K_OFF, None))
    # The pass is drawn at 1/PLANE_STEP of the resolution and read bilinearly: a target
    # pixel covers PLANE_STEP pixels, and the read reaches one target pixel further.
    n = 2 * PLANE_STEP + 1
    core = cv2.erode(on.astype(np.uint8), np.ones((n, n))).astype(bool).ravel()
    hits = plane_hits(POSE, K_OFF, gx[core], gy[core])
    # The object does not occlude the plane's pass; interior values are the affine ratio
    # (perspective-correct, float32 as for radiance: 2e-6; read bilinearly from pixels
    # PLANE_STEP wide, it departs from it by h² f''/8 more: the ratio changes by 0.5 over
    # ~500 px and perspective bends it by under a third across them, so f'' < 1e-5 per px²
    # and the read adds under 5e-6), outside the plane exactly 1.
    np.testing.assert_allclose(out.shadow.ravel()[core], ratio(hits), rtol=0, atol=1e-5)
    grow = cv2.dilate(on.astype(np.uint8), np.ones((n, n))).astype(bool)
    assert np.all(out.shadow[~grow] == 1.0)
    # The box spans the plane's pixels, which contain the board's.
    ys, xs = np.nonzero(out.shadow != 1)
    assert out.bbox == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    pinhole.update_shadow_ratio(np.full(4, 0.5, np.float32))
    s = pinhole.render(POSE).shadow
    np.testing.assert_allclose(s.ravel()[core], 0.5, atol=1e-6)  # constant: exact
    pinhole.clear_shadow_plane()
    assert pinhole.render(POSE).shadow is None


def test_roi_rendering_equals_whole_canvas_rendering(lens):
    full = make(W, H, K, DIST, samples=4, roi=False)
    verts, faces, rad = cube([0.10, -0.15, 0.0], [0.20, -0.05, 0.10])
    plane = np.array([[-0.1, 0.1, 0], [0.4, 0.1, 0], [0.4, -0.3, 0], [-0.1, -0.3, 0]],
                     np.float32)
    # A pose that puts the cube near the image corner, partly outside the frame.
    poses = [POSE, look_at([0.45, -0.40, 0.35], [-0.05, -0.05, 0.0])]
    for r in (lens, full):
        r.set_mesh(verts, faces, closed=True)
        r.set_radiance(rad)
        r.set_shadow_plane(plane, QUAD, np.linspace(0.3, 0.9, 4, dtype=np.float32))
    for T in poses:
        a, b = lens.render(T), full.render(T)
        # The sub-window's projection differs from the whole canvas's by rounding only:
        # a sample lying within ~1e-6 px of an edge may flip; so compare sums and maxima.
        for x, y in ((a.alpha, b.alpha), (a.shadow, b.shadow), (a.radiance, b.radiance)):
            assert np.abs(x - y).max() <= 0.25 + 1e-6
            assert np.abs(x - y).sum() < 2.0
        assert a.bbox == b.bbox
        assert a.timings_ms.keys() == {"render", "read", "distort"}
    lens.clear_shadow_plane()
    full.release()


def test_shadow_pass_is_bounded_by_its_dark_triangles(lens):
    """Only triangles with a corner darker than 1 − SHADOW_EPS are drawn: the shadow then
    equals the whole plane's within SHADOW_EPS, over a much smaller box."""
    from ar_relight.prt.plane import plane_grid
    from ar_relight.render.shadow_plane import SHADOW_EPS

    full = make(W, H, K, DIST, samples=4, roi=False)
    verts, faces = plane_grid(np.array([[0.10, -0.15, 0.0], [0.20, -0.05, 0.04]]), 33)
    d = np.linalg.norm(verts[:, :2] - (0.15, -0.1), axis=1)
    # A soft shadow around the centre, exactly 1 beyond 5 cm, plus ratios just inside the
    # tolerance further out (left out of the pass, within SHADOW_EPS of the truth).
    ratio = np.where(d < 0.05, 0.4 + 12 * d, 1.0).astype(np.float32)
    ratio[d > 0.12] = 1.0 - SHADOW_EPS / 2
    for r in (lens, full):
        r.set_shadow_plane(verts, faces, ratio)
    a, b = lens.render(POSE), full.render(POSE)
    assert np.abs(a.shadow - b.shadow).max() <= SHADOW_EPS
    assert b.shadow.min() < 0.5 and np.array_equal(a.shadow < 0.99, b.shadow < 0.99)
    box = a.bbox
    assert (box[2] - box[0]) * (box[3] - box[1]) < 0.25 * W * H
    lens.update_shadow_ratio(np.ones(len(verts), np.float32))  # nothing dark: no pass
    c = lens.render(POSE)
    assert np.all(c.shadow == 1.0) and c.bbox == c.object_bbox  # the object's alone
    lens.clear_shadow_plane()
    full.release()


def test_camera_bounded_shadow_pass_changes_no_byte(lens):
    """With the camera's unchanged darkening as the bound, the composite is the whole
    plane's byte for byte (the pixels the object only partly covers may move a level: the
    frame under them is blended), while the pass covers less than with SHADOW_EPS."""
    from ar_relight.prt.plane import plane_grid
    from ar_relight.render.composite import Compositor
    from ar_relight.render.shadow_plane import SHADOW_EPS

    z = np.arange(256, dtype=np.float64)[:, None]
    comp = Compositor(np.repeat((z / 255) ** 2.2 + 1e-6, 3, 1).astype(np.float32))
    eps = comp.radiometry.unchanged_darkening
    assert eps > 2 * SHADOW_EPS
    full = make(W, H, K, DIST, samples=4, roi=False)
    cam = make(W, H, K, DIST, samples=4, shadow_eps=eps)
    verts, faces = plane_grid(np.array([[0.05, -0.2, 0.0], [0.25, 0.0, 0.04]]), 41)
    d = np.linalg.norm(verts[:, :2] - (0.15, -0.1), axis=1)
    # An area light's soft shadow: darkening falling off as d⁻³ far from the object.
    ratio = (1.0 - np.minimum(0.6, 2e-5 / np.maximum(d, 1e-3) ** 3)).astype(np.float32)
    cube_v, cube_f, rad = cube([0.13, -0.12, 0.0], [0.17, -0.08, 0.04])
    frame = np.random.default_rng(4).integers(0, 256, (H, W, 3)).astype(np.uint8)
    outs = []
    for r in (full, lens, cam):
        r.set_mesh(cube_v, cube_f, closed=True)
        r.set_radiance(rad)
        r.set_shadow_plane(verts, faces, ratio)
        o = r.render(POSE)
        out, _ = comp.composite(frame, 1 / 30, o.radiance, o.alpha, o.shadow, o.bbox)
        outs.append((o, out))
    (of, ref), (ol, _), (oc, got) = outs
    rim = (of.alpha > 0) & (of.alpha < 1)
    diff = np.abs(got.astype(int) - ref).max(axis=-1)
    assert np.all(diff[~rim] == 0) and diff.max() <= 1
    area = [(b[2] - b[0]) * (b[3] - b[1]) for b in (ol.bbox, oc.bbox)]
    assert area[1] < area[0]
    with pytest.raises(Exception, match="shadow_eps"):
        make(W, H, K, DIST, shadow_eps=-0.1)
    lens.clear_shadow_plane()
    for r in (full, cam):
        r.release()


def test_object_behind_the_camera_renders_nothing(lens):
    verts, faces, rad = cube([0.10, -0.15, 0.0], [0.20, -0.05, 0.10])
    away = look_at([0.15, 0.30, 0.05], [0.15, 0.60, 0.05])  # looking away from the cube
    full = make(W, H, K, DIST, samples=4, roi=False)  # so GL itself clips everything
    for r in (lens, full):
        r.set_mesh(verts, faces, closed=True)
        r.set_radiance(rad)
        out = r.render(away)
        assert out.alpha.max() == 0 and out.radiance.max() == 0 and out.bbox is None
        with r.context:
            assert r.context.error == "GL_NO_ERROR"
    full.release()


def test_geometry_crossing_the_camera_plane_is_clipped_cleanly(pinhole):
    # One big triangle on the table reaching behind the camera: the ROI gives up (whole
    # canvas) and GL clips at the near plane. Coverage must match ray casting on the table.
    T = look_at([0.0, 0.0, 0.3], [0.0, 0.6, 0.0])
    tri = np.array([[-2.0, -1.0, 0], [2.0, -1.0, 0], [0.0, 3.0, 0]], np.float32)
    pinhole.set_mesh(tri, [[0, 1, 2]], closed=False)
    pinhole.set_radiance(np.ones((3, 3)))
    out = pinhole.render(T)
    assert np.all(np.isfinite(out.radiance))
    gx, gy = pixel_grid()
    R = T[:3, :3]
    down = (np.c_[gx, gy, np.ones(H * W)] @ np.linalg.inv(K_OFF).T @ R)[:, 2] < 0
    hits = plane_hits(T, K_OFF, gx, gy)
    ref = down & Path(tri[:, :2]).contains_points(hits[:, :2])
    mask = (out.alpha >= 0.5).ravel()
    assert ref.sum() > 50_000
    # Its two long edges cross the frame over ~1,100 px; only pixels whose centre lies within
    # the MSAA quantisation of an edge may differ (72 measured). A wrong near-plane clip would
    # lose or add whole regions.
    assert (mask ^ ref).sum() < 300


def test_renderers_interleave_and_move_between_threads(lens, pinhole):
    # Each call makes its own context current and releases it: two renderers alternate
    # freely, and one built on this thread renders on another (as the pipeline's video
    # thread does). A context left current here would make the other thread draw nothing.
    for r in (lens, pinhole):
        r.set_mesh(BOARD, QUAD, closed=False)
        r.set_radiance(np.ones((4, 3)))
    here = [lens.render(POSE).alpha, pinhole.render(POSE).alpha]
    there = {}

    def work():
        there["out"] = [lens.render(POSE).alpha, pinhole.render(POSE).alpha]

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert here[0].sum() > 40_000
    for a, b in zip(here, there["out"], strict=True):
        np.testing.assert_array_equal(a, b)


def test_show_draws_images_upright(aliased):
    # show() itself needs a window; its drawing is checked on an offscreen target.
    ctx = aliased.context
    img = np.random.default_rng(2).random((24, 32, 4)).astype(np.float32)
    with ctx:  # _draw_image is called with the context current, as show() does
        fbo = ctx.framebuffer([ctx.renderbuffer((32, 24), 4, dtype="f4")])
        aliased._draw_image(fbo, img)
        got = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(24, 32, 4)
        fbo.release()
    np.testing.assert_allclose(got[::-1], img, atol=1e-6)
    with pytest.raises(InputError, match="window"):
        aliased.show(img)


def test_window_without_a_display_is_an_input_error(monkeypatch):
    from ar_relight.render import Renderer

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(InputError, match="window: no display"):
        Renderer(W, H, K, DIST, window=True)


def test_bad_input_is_refused(lens):
    with pytest.raises(InputError, match="samples"):
        make(W, H, K, DIST, samples=64)
    with pytest.raises(ShapeError, match="vertices"):
        lens.set_mesh(np.zeros((4, 2)), QUAD, closed=True)
    with pytest.raises(InputError, match="faces"):
        lens.set_mesh(BOARD, QUAD + 2, closed=True)
    with pytest.raises(InputError, match="faces"):
        lens.set_mesh(BOARD, QUAD.astype(float), closed=True)
    lens.set_mesh(BOARD, QUAD, closed=True)
    with pytest.raises(ShapeError, match="radiance"):
        lens.set_radiance(np.ones((5, 3)))
    with pytest.raises(ShapeError, match="NaN"):
        lens.set_radiance(np.full((4, 3), np.nan))
    with pytest.raises(InputError, match="set_shadow_plane"):
        lens.update_shadow_ratio(np.ones(4))
    with pytest.raises(ShapeError, match="T_cam_world"):
        lens.render(np.eye(3))
    r = make(64, 48, K, None)
    r.release()
    r.release()  # twice is fine
    with pytest.raises(InputError, match="release"):
        r.render(np.eye(4))
