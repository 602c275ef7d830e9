import itertools

import pytest

from mixline.identify import IdentificationError, identify


def test_measurement_within_tolerance_picks_the_type(catalogue):
    m = identify(catalogue, 707.0, 524.0, tolerance_mm=15.0)
    assert m.product.name == "compact-700"
    assert (m.d_width_mm, m.d_height_mm) == (7.0, -6.0)
    assert m.distance_mm == pytest.approx(9.2195, abs=1e-4)


def test_exact_nominal_sizes_identify_every_type(catalogue, cell):
    for p in catalogue.products:
        assert (
            identify(catalogue, p.width_mm, p.height_mm, cell.light_screen_tolerance_mm).product
            is p
        )


def test_tolerance_applies_to_width_and_height_separately(catalogue):
    # 16 mm off in width alone is out, though 16 mm is close in the Euclidean sense.
    with pytest.raises(IdentificationError):
        identify(catalogue, 716.0, 530.0, tolerance_mm=15.0)


def test_no_match_names_the_nearest_types_and_distances(catalogue):
    with pytest.raises(IdentificationError) as err:
        identify(catalogue, 740.0, 550.0, tolerance_mm=15.0)
    # (740, 550) is sqrt(40^2 + 20^2) = 44.7 mm from both 700 x 530 and 780 x 570.
    assert err.value.nearest[:2] == [("compact-700", 44.7), ("standard-780", 44.7)]
    assert "no product type within 15 mm of 740 x 550 mm" in str(err.value)
    assert "compact-700 at 44.7 mm" in str(err.value)


def test_several_matches_are_an_error_naming_them(catalogue):
    with pytest.raises(IdentificationError) as err:
        identify(catalogue, 740.0, 550.0, tolerance_mm=50.0)
    assert [n for n, _ in err.value.nearest] == ["compact-700", "standard-780"]
    assert "2 product types within 50 mm" in str(err.value)


def test_catalogue_types_are_apart_beyond_the_light_screen_tolerance(catalogue, cell):
    tol = cell.light_screen_tolerance_mm
    for a, b in itertools.combinations(catalogue.products, 2):
        assert abs(a.width_mm - b.width_mm) > 2 * tol or abs(a.height_mm - b.height_mm) > 2 * tol


def test_nonsense_measurements_are_refused(catalogue):
    with pytest.raises(ValueError, match="positive"):
        identify(catalogue, -1.0, 530.0, tolerance_mm=15.0)
    with pytest.raises(ValueError, match="tolerance"):
        identify(catalogue, 700.0, 530.0, tolerance_mm=0.0)


def test_check_distinguishable_needs_twice_the_tolerance(catalogue):
    from mixline.identify import check_distinguishable

    check_distinguishable(catalogue, 15.0)  # the bundled line: fine
    # compact-700 and standard-780 differ by 80 mm in width and 40 mm in height: two
    # readings 40 mm apart can then match both when the tolerance is 40 mm.
    check_distinguishable(catalogue, 39.9)
    with pytest.raises(ValueError, match="compact-700 and standard-780 differ by only 80 mm"):
        check_distinguishable(catalogue, 40.0)
