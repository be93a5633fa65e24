"""The a-posteriori error estimate (mtiso.analysis.estimate): its reconstruction and
gradient, its accuracy where the answer is known, NaN, closed and "below" surfaces,
components, the trust flags and the argument checks."""

import math
import re

import numpy as np
import pytest

import mtiso
from mtiso.analysis.estimate import estimate_errors
from mtiso.analysis.spheres import sphere_truth, sphere_volume
from mtiso.extract import pad_with_background
from mtiso.study.estimate import ellipsoid_area
from naive import keys_six


def _sample(data, sign=1.0, pad=0, background=0.0, points=None, noise=0.0):
    from mtiso.kernels.estimate import sample_points

    out = np.empty((len(points), 4))
    sample_points(data, sign, pad, background, noise, np.ascontiguousarray(points), out)
    return out


@pytest.mark.parametrize("dtype, order", [(np.float64, "C"), (np.int16, "F")])
def test_value_is_keys_six_point_reconstruction_and_gradient_its_derivative(dtype, order):
    rng = np.random.default_rng(1)
    data = np.asarray(rng.integers(-50, 50, (8, 7, 9)), dtype=dtype, order=order)
    points = rng.uniform(0, 1, (300, 3)) * (np.array(data.shape) - 1)
    out = _sample(data, points=points)
    np.testing.assert_allclose(out[:, 0], keys_six(data, points), rtol=0, atol=1e-11)
    h = 1e-5
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        central = (_sample(data, points=points + step)[:, 0]
                   - _sample(data, points=points - step)[:, 0]) / (2 * h)
        np.testing.assert_allclose(out[:, 1 + axis], central, rtol=0, atol=1e-5)
    # the virtual view: negated and padded as extract(close=True, inside="below") meshes it
    padded = pad_with_background(np.negative(data, dtype=np.float64), 3.0)
    points = rng.uniform(0, 1, (300, 3)) * (np.array(padded.shape) - 1)
    out = _sample(data, -1.0, 1, float(padded[0, 0, 0]), points)
    np.testing.assert_array_equal(out[:, 0], _sample(padded, points=points)[:, 0])
    np.testing.assert_allclose(out[:, 0], keys_six(padded, points), rtol=0, atol=1e-11)


def test_the_reconstruction_is_exact_for_cubics_where_it_has_3_samples_a_side():
    # O(h^4): Keys' 6-point rule reproduces cubics (Catmull-Rom only quadratics)
    x, y, z = np.indices((10, 11, 12)).astype(np.float64)
    cubic = 0.01 * x ** 3 - 0.02 * y ** 2 * z + 0.03 * x * y * z + 0.004 * z ** 3 - y
    points = np.random.default_rng(2).uniform(2, 7, (200, 3))
    px, py, pz = points.T
    expected = 0.01 * px ** 3 - 0.02 * py ** 2 * pz + 0.03 * px * py * pz + 0.004 * pz ** 3 - py
    np.testing.assert_allclose(_sample(cubic, points=points)[:, 0], expected, rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("scheme, aux", [("6", "linear"), ("24", "cubic"), ("5", "linear")])
@pytest.mark.parametrize("radius", [4.0, 7.0])
def test_spheres_estimate_within_3_percent_of_the_true_error(scheme, aux, radius):
    data, _ = sphere_volume(radius, offset=(0.31, 0.62, 0.17))
    # the same values in float64: the estimate's float32 build would compile 25 s more in
    # the suite (the reconstruction's int16 F test covers the readers of other dtypes)
    data = data.astype(np.float64)
    surface = mtiso.extract(data, 0.0, scheme=scheme, aux=aux)
    est = estimate_errors(data, surface)
    true_volume, true_area = sphere_truth(radius)
    for name, truth in (("volume", true_volume), ("area", true_area)):
        true_error = getattr(surface, name) / truth - 1.0
        assert abs(est[f"{name}_rel_error"] - true_error) <= 0.03 * abs(true_error), name
        assert est[name] == pytest.approx(getattr(surface, name), rel=1e-12)
    assert est["trustworthy"] and est["reasons"] == []
    assert est["volume_correction"] > 0  # the mesh lies inside: its volume is too small
    assert est["mean_displacement_voxels"] > 0


def _quadratic_ellipsoid(axes, centre, shape):
    grid = np.indices(shape).astype(np.float64)
    q = sum(((grid[k] - centre[k]) / axes[k]) ** 2 for k in range(3))
    return 1.0 - q


def test_a_quadratic_field_is_reconstructed_exactly_so_the_estimate_is_the_truth():
    # the reconstruction reproduces quadratics: the reconstructed surface is the ellipsoid
    axes, centre = (7.0, 5.0, 4.0), (10.3, 8.6, 7.45)
    data = _quadratic_ellipsoid(axes, centre, (21, 18, 16))
    surface = mtiso.extract(data, 0.0)
    est = estimate_errors(data, surface)
    true_volume = 4.0 / 3.0 * math.pi * np.prod(axes)
    true_area = ellipsoid_area(*axes)
    assert surface.volume / true_volume - 1 < -0.005  # a mesh error well above the test's
    assert est["volume_estimate"] == pytest.approx(true_volume, rel=1e-4)
    assert est["area_estimate"] == pytest.approx(true_area, rel=1e-4)


def test_a_linear_field_is_meshed_exactly_so_the_estimate_is_zero():
    axis = np.arange(12.0)
    data = (0.3 * axis[:, None, None] - 0.5 * axis[None, :, None] + 0.2 * axis[None, None, :]
            + np.zeros((12, 12, 12)))
    surface = mtiso.extract(data, 0.25, scheme="24", aux="cubic")
    est = estimate_errors(data, surface)
    assert abs(est["volume_correction"]) < 1e-10 * est["area"]
    assert abs(est["area_correction"]) < 1e-10 * est["area"]
    assert est["max_displacement_voxels"] < 1e-12
    assert est["open"] and not est["trustworthy"]
    assert "the surface is open" in est["reasons"][0]


def test_anisotropic_spacing_is_measured_in_world_units():
    spacing = np.array([0.8, 1.3, 1.0])
    radius, centre = 6.0, np.array([9.1, 8.7, 9.4])
    shape = tuple(int(n) for n in np.ceil(2 * centre / spacing) + 1)
    world = np.indices(shape).T * spacing
    # float64 in C order, as every other full estimate here: each dtype and order is a
    # build of its own (about 20 s), and CI has the time for one
    data = np.ascontiguousarray((radius - np.linalg.norm(world - centre, axis=-1)).T)
    surface = mtiso.extract(data, 0.0, spacing=spacing)
    est = estimate_errors(data, surface)
    for name, truth in zip(("volume", "area"), sphere_truth(radius)):
        true_error = getattr(surface, name) / truth - 1.0
        assert abs(est[f"{name}_rel_error"] - true_error) <= 0.05 * abs(true_error), name


def test_nan_points_are_skipped_and_counted():
    data, centre = sphere_volume(5.0, offset=(0.4, 0.2, 0.7))
    clean = estimate_errors(data, mtiso.extract(data, 0.0))
    far = data.copy()
    far[0, 0, 0] = np.nan  # no tap of any point of the surface reads it
    est = estimate_errors(far, mtiso.extract(far, 0.0))
    assert est["skipped_nonfinite"] == 0
    assert est["volume_correction"] == clean["volume_correction"]
    near = data.copy()
    c = np.round(centre).astype(int)
    near[c[0] + 5, c[1], c[2]] = np.nan  # just outside the surface
    surface = mtiso.extract(near, 0.0)
    est = estimate_errors(near, surface)
    assert est["skipped_nonfinite"] > 0
    assert np.isfinite([est["volume_estimate"], est["area_estimate"]]).all()
    slab = data.copy()
    slab[c[0] - 1:c[0] + 2] = np.nan  # through the sphere
    est = estimate_errors(slab, mtiso.extract(slab, 0.0))
    assert np.isfinite(est["volume_estimate"]) and not est["trustworthy"]
    assert any("at NaN or infinity" in reason for reason in est["reasons"])


def test_inside_below_gives_the_estimate_of_the_negated_volume():
    data, _ = sphere_volume(4.5, offset=(0.1, 0.5, 0.3))
    for close in (False, True):
        above = estimate_errors(data, mtiso.extract(data, 0.25, close=close))
        below = estimate_errors(-data, mtiso.extract(-data, -0.25, inside="below", close=close))
        for key in ("volume_estimate", "area_estimate", "volume_rel_error", "area_rel_error"):
            assert below[key] == pytest.approx(above[key], rel=1e-12, abs=1e-15), key


def test_close_reads_the_padded_volume_the_extraction_meshed():
    data, _ = sphere_volume(5.0, offset=(0.4, 0.2, 0.7))
    inner = estimate_errors(data, mtiso.extract(data, 0.0, close=True))
    plain = estimate_errors(data, mtiso.extract(data, 0.0))
    assert inner["volume_estimate"] == pytest.approx(plain["volume_estimate"], rel=1e-12)
    cut = data[6:]  # the sphere leaves the volume at its first layer
    closed = mtiso.extract(cut, 0.0, close=True)
    est = estimate_errors(cut, closed)
    # the same surface from the padded volume itself, not closed: the same estimate
    padded = pad_with_background(cut, 0.0)
    explicit = mtiso.extract(padded, 0.0, affine=closed.affine)
    np.testing.assert_array_equal(explicit.vertices, closed.vertices)
    est_explicit = estimate_errors(padded, explicit)
    for key in ("volume_estimate", "area_estimate", "skipped_flat", "far"):
        assert est[key] == pytest.approx(est_explicit[key], rel=1e-12), key
    assert not est["open"] and not est_explicit["open"]  # the padding closes both
    open_est = estimate_errors(cut, mtiso.extract(cut, 0.0))
    assert open_est["open"] and not open_est["trustworthy"]


def test_components_are_estimated_each_as_alone():
    a, _ = sphere_volume(3.5, offset=(0.2, 0.6, 0.1))
    b, _ = sphere_volume(5.0, offset=(0.7, 0.3, 0.4))
    both = np.full((a.shape[0] + b.shape[0], b.shape[1], b.shape[2]), -5.0)
    both[:a.shape[0], :a.shape[1], :a.shape[2]] = a
    both[a.shape[0]:] = b
    # noise=False: the samples' noise is one figure for the whole volume (here the
    # spheres' sixth differences, not noise), and each sphere alone gives a different one
    est = estimate_errors(both, mtiso.extract(both, 0.0), noise=False)
    comps = est["components"]
    assert len(comps["faces"]) == 2
    for k, alone in enumerate((a, b)):
        single = estimate_errors(alone, mtiso.extract(alone, 0.0), noise=False)
        assert comps["volume_estimate"][k] == pytest.approx(single["volume_estimate"],
                                                            rel=1e-9)
        assert comps["area_rel_error"][k] == pytest.approx(single["area_rel_error"], rel=1e-6)
    assert est["volume_estimate"] == pytest.approx(comps["volume_estimate"].sum(), rel=1e-12)
    assert comps["trustworthy"].all()


def test_the_synthetic_noise_is_white_of_unit_variance_and_a_function_of_the_point():
    zeros = np.zeros((40, 40, 40))
    points = np.indices(zeros.shape).reshape(3, -1).T.astype(np.float64)
    noise = _sample(zeros, noise=1.0, points=points)[:, 0].reshape(zeros.shape)
    assert abs(noise.mean()) < 0.01 and abs(noise.var() - 1.0) < 0.02
    for axis in range(3):  # neighbours uncorrelated
        assert abs(np.mean(noise * np.roll(noise, 1, axis=axis))) < 0.02
    again = _sample(zeros, noise=1.0, points=points[::-1])[::-1, 0]
    assert again.tobytes() == noise.ravel().tobytes()


def test_the_area_the_samples_noise_adds_is_removed_from_the_estimate():
    radius, sigma = 12.0, 0.02  # voxels: the field's gradient is 1
    clean = sphere_volume(radius, offset=(0.3, 0.6, 0.2))[0].astype(np.float64)
    noisy = clean + np.random.default_rng(2).normal(0.0, sigma, clean.shape)
    surface = mtiso.extract(noisy, 0.0)
    est = estimate_errors(noisy, surface)
    plain = estimate_errors(noisy, surface, noise=False)
    smooth = estimate_errors(clean, mtiso.extract(clean, 0.0))
    assert est["noise_voxels"] == pytest.approx(sigma, rel=0.1)
    assert smooth["noise_voxels"] < 0.05 * sigma
    # the reconstruction of noisy samples has the noise's roughness: more area
    assert plain["area_estimate"] - smooth["area_estimate"] > 3e-4 * smooth["area"]
    assert est["area_noise_correction"] < 0
    assert (abs(est["area_estimate"] - smooth["area_estimate"])
            < 0.2 * (plain["area_estimate"] - smooth["area_estimate"]))
    true_error = surface.area / sphere_truth(radius)[1] - 1.0
    assert abs(est["area_rel_error"] - true_error) <= 0.25 * abs(true_error)
    assert est["volume_estimate"] == plain["volume_estimate"]  # the noise: area only


def test_thin_objects_are_flagged():
    thin_data, _ = sphere_volume(1.2, offset=(0.3, 0.3, 0.3))
    est = estimate_errors(thin_data, mtiso.extract(thin_data, 0.0))
    assert not est["trustworthy"] and est["thin_share"] > 0.5
    assert any("thinner than 3 voxels" in reason for reason in est["reasons"])
    assert not est["components"]["trustworthy"][0]
    thick, _ = sphere_volume(2.0, offset=(0.3, 0.3, 0.3))
    assert estimate_errors(thick, mtiso.extract(thick, 0.0))["thin_share"] == 0.0


def test_an_empty_surface_is_not_trustworthy():
    data = np.zeros((4, 4, 4))
    with pytest.warns(UserWarning):
        surface = mtiso.extract(data, 1.0)
    est = estimate_errors(data, surface)
    assert est["reasons"] == ["the surface is empty"] and est["volume_rel_error"] is None


@pytest.mark.parametrize("kwargs, message", [
    ({"newton_steps": 0}, "newton_steps must be an integer > 0 and at most 20, got 0"),
    ({"newton_steps": 2.0}, "newton_steps must be an integer > 0 and at most 20, got 2.0"),
    ({"tolerance": -1.0}, "tolerance must be a number > 0, got -1.0"),
    ({"far": "x"}, "far must be a number > 0, got 'x'"),
    ({"far_share": 2}, "far_share must be a number > 0 and at most 1, got 2"),
    ({"thin": math.nan}, "thin must be a number > 0 and at most 64, got nan"),
    ({"thin_share": True}, "thin_share must be a number > 0 and at most 1, got True"),
    ({"samples": 1.5}, "samples must be an integer > 0, got 1.5"),
    ({"noise": 1}, "noise must be True or False, got 1"),
    ({"components": "yes"}, "components must be True or False, got 'yes'"),
])
def test_bad_options_raise_one_value_error_each(kwargs, message):
    data, _ = sphere_volume(2.0)
    surface = mtiso.extract(data, 0.0)
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        estimate_errors(data, surface, **kwargs)


def test_bad_data_and_surfaces_raise():
    data, _ = sphere_volume(3.0)
    surface = mtiso.extract(data, 0.0)
    with pytest.raises(ValueError, match="^surface must be a mtiso.Surface, got ndarray$"):
        estimate_errors(data, data)
    with pytest.raises(ValueError, match="^volume must be 3D, got 2D"):
        estimate_errors(data[0], surface)
    with pytest.raises(ValueError, match="^data does not match the surface: its vertices "
                                         "span index"):
        estimate_errors(data[:5], surface)
    broken = mtiso.Surface(vertices=surface.vertices * np.nan, faces=surface.faces, level=0.0,
                           scheme="6", aux="linear")
    with pytest.raises(ValueError, match="^surface has non-finite vertices$"):
        estimate_errors(data, broken)
