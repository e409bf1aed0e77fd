"""The exact glTF truth of a sphere (``world.sphere_truth``): its kernel against its NumPy
reference, energy by the BRDF's own bounds in a constant map, the sphere's coverage against
its projected disc, bad input."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.errors import ParameterError


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _map_terms(env):
    h = env.shape[0]
    dirs = pixel_directions(h).reshape(-1, 3)
    power = (env.astype(np.float64) * pixel_solid_angles(h)[..., None]).reshape(-1, 3)
    return np.ascontiguousarray(dirs), np.ascontiguousarray(power)


@pytest.mark.parametrize("metallic, rough", [(0.0, 0.3), (1.0, 0.2), (0.4, 0.8)])
def test_the_kernel_is_its_numpy_reference(metallic, rough):
    """Random normals and views (some facing away: those are black) under a random map."""
    from ar_relight.world.sphere_truth import shade_kernel, shade_reference

    rng = np.random.default_rng(7)
    n, v = _unit(rng, 64), _unit(rng, 64)
    dirs, power = _map_terms(rng.uniform(0, 2, (16, 32, 3)).astype(np.float32))
    base = np.array([0.7, 0.3, 0.1])
    out = np.zeros((64, 3))
    shade_kernel(n, v, dirs, power, base, metallic, rough ** 2, out)
    want = shade_reference(n, v, dirs, power, base, metallic, rough ** 2)
    np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-12)
    assert np.all(out[np.sum(n * v, axis=1) <= 0] == 0) and np.any(out > 0)


def test_energy_in_a_white_map_is_the_brdf_s_own_bounds():
    """A white map (radiance 1) seen along the normal, at two normals. A metal of white base
    (F = 1) reflects the GGX lobe's directional albedo: at most 1, and single scattering
    loses under 1 % at α = 0.04 (Kulla & Conty 2017). glTF's dielectric (white base, roughness
    1) reflects at most 1 (1 − F of the diffuse lobe's 1 plus F of the specular's at most 1)
    and at least its diffuse lobe's share: seen along the normal v·h ≥ cos 45° for every
    light above the horizon, so F ≤ 0.04 + 0.96 (1 − cos 45°)⁵ < 0.043 and the diffuse
    lobe reflects over 0.957. The bounds are widened by 1 % for the sum over 128 rows of
    pixels (a lobe 6° wide on 1.4° pixels)."""
    from ar_relight.world.sphere_truth import shade_kernel

    dirs, power = _map_terms(np.ones((128, 256, 3), np.float32))
    n = v = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    out = np.zeros((2, 3))
    shade_kernel(n, v, dirs, power, np.ones(3), 1.0, 0.2 ** 2, out)
    assert np.all((out >= 0.98) & (out <= 1.01)), out
    shade_kernel(n, v, dirs, power, np.ones(3), 0.0, 1.0, out)
    assert np.all((out >= 0.947) & (out <= 1.01)), out


def test_the_sphere_covers_its_projected_disc():
    """A sphere on the camera's axis projects to a disc of radius f r / √(D² − r²): the summed
    coverage is its area within the sub-pixel rays' error (each pixel the silhouette crosses
    off by at most 1 / sub of itself, over 1.5 × the perimeter's pixels); the centre pixel
    wholly covered, a corner not at all; a white metal's radiance there its lobe's albedo (as
    in the white map above, over the same 128 rows)."""
    from ar_relight.world.sphere_truth import sphere_image

    w, h, f, r, dist, sub = 96, 80, 120.0, 0.05, 0.4, 4
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    T = np.eye(4)
    T[2, 3] = dist  # the sphere at the world's origin, dist ahead of the camera
    white = np.ones((128, 256, 3), np.float32)
    img, cov = sphere_image(white, np.zeros(3), r, K, T, (w, h),
                            np.ones(3), 1.0, 0.2, sub=sub)
    rad = f * r / np.sqrt(dist ** 2 - r ** 2)
    assert abs(cov.sum() - np.pi * rad ** 2) <= 1.5 * 2 * np.pi * rad / sub
    assert cov[h // 2, w // 2] == 1 and cov[0, 0] == 0
    assert img.dtype == np.float32 and np.all(img[cov == 0] == 0)
    assert 0.98 <= img[h // 2, w // 2].min() <= img[h // 2, w // 2].max() <= 1.01
    box = (30, 20, 70, 60)  # a box gives the same pixels there, zero elsewhere
    part, pcov = sphere_image(white, np.zeros(3), r, K, T, (w, h),
                              np.ones(3), 1.0, 0.2, box=box, sub=sub)
    np.testing.assert_allclose(part[20:60, 30:70], img[20:60, 30:70], rtol=1e-6)
    assert not part[:20].any() and not pcov[:, :30].any()


@pytest.mark.parametrize("kw, name", [({"roughness": 1.5}, "roughness"),
                                      ({"metallic": -0.1}, "metallic"),
                                      ({"sub": 0}, "sub")])
def test_bad_input_names_the_argument(kw, name):
    from ar_relight.world.sphere_truth import sphere_image

    args = {"base": np.ones(3), "metallic": 0.0, "roughness": 0.5, "sub": 1, **kw}
    with pytest.raises(ParameterError, match=name):
        sphere_image(np.ones((8, 16, 3), np.float32), np.zeros(3), 0.05, np.eye(3), np.eye(4),
                     (8, 8), args.pop("base"), args.pop("metallic"), args.pop("roughness"),
                     **args)
