"""Round trip of the geodetic helpers the emulator added to atmo_deploy.frames."""

import numpy as np

from atmo_deploy.frames import geodetic_to_ned, ned_to_geodetic


def test_geodetic_round_trip_and_scale():
    origin = (34.1374, -118.1257, 230.0)
    ned = np.array([12.5, -3.25, -1.5])
    lat, lon, alt = ned_to_geodetic(ned, *origin)
    assert alt == 231.5
    # one degree of latitude is ~111.32 km on the equatorial radius
    assert abs((lat - origin[0]) * 111319.49 - 12.5) < 1e-3
    assert lon < origin[1]  # west of the origin
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, *origin), ned, atol=1e-9)


def test_single_quaternion_closed_form_matches_the_general_conversion():
    from atmo_deploy.frames import quat_enu_flu_to_ned_frd, quat_enu_flu_to_ned_frd_one

    rng = np.random.default_rng(1)
    quats = rng.normal(size=(1000, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    general = quat_enu_flu_to_ned_frd(quats)
    closed = np.array([quat_enu_flu_to_ned_frd_one(q) for q in quats])
    np.testing.assert_allclose(closed, general, atol=1e-12)
    # level, nose east in ENU is yaw +90 deg in NED
    np.testing.assert_allclose(quat_enu_flu_to_ned_frd_one([1, 0, 0, 0]),
                               [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
