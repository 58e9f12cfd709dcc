"""The LIGGGHTS reader (siloflow.io.liggghts) on the real LIGGGHTS 3.8.0 dump in tests/data/liggghts/.

The fixture is a bed of 300 steel spheres settled for 2 s in a cylinder (README there); its
contact forces must balance the weights.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from siloflow.io.liggghts import list_liggghts_frames, read_dump_frame, read_liggghts

DATA = Path(__file__).parent / "data" / "liggghts"
BED, PAIRS, WALLS = DATA / "bed.dump", DATA / "pairs.dump", DATA / "walls.dump"
G = 9.81
STEPS = 200000
PAIR_KEYWORDS = "pos id force delta contactPoint"   # as in in.bed
WALL_KEYWORDS = "pos id force delta"


@pytest.fixture(scope="module")
def bed():
    return read_liggghts(BED, PAIRS, WALLS, timestep=1e-5)


def _lines(path):
    return path.read_text().splitlines()


def _write(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def _table(lines):
    """(header index, column names) of the last ITEM: ATOMS / ITEM: ENTRIES line."""
    k = max(i for i, line in enumerate(lines) if line.startswith(("ITEM: ATOMS", "ITEM: ENTRIES")))
    return k, lines[k].split()[2:]


def _rewrite(src, dst, columns=None, rows=None, rename=None):
    """A copy of a one-frame dump with its columns reordered/selected (``columns``: names in the
    new order), each row's values transformed (``rows``: list[str] → list[str]) and/or columns
    renamed (``rename``: old → new name)."""
    lines = _lines(src)
    k, names = _table(lines)
    pick = [names.index(c) for c in (columns or names)]
    header = [(rename or {}).get(names[p], names[p]) for p in pick]
    out = lines[:k] + [" ".join(lines[k].split()[:2] + header)]
    for line in lines[k + 1:]:
        values = line.split()
        if rows is not None:
            values = rows(values)
        out.append(" ".join(values[p] for p in pick))
    return _write(dst, out)


def _contact_sum(snapshot):
    ids = snapshot.id
    total = np.zeros((ids.size, 3))
    c, w = snapshot.contacts, snapshot.wall_contacts
    np.add.at(total, np.searchsorted(ids, c.pair[:, 0]), c.force)
    np.add.at(total, np.searchsorted(ids, c.pair[:, 1]), -c.force)
    np.add.at(total, np.searchsorted(ids, w.pair[:, 0]), w.force)
    return total


def _same(a, b):
    for name in ("id", "species", "radius", "position", "velocity", "angular_velocity", "orientation"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for table in ("contacts", "wall_contacts"):
        for name in ("pair", "force", "point", "overlap", "spring"):
            np.testing.assert_array_equal(getattr(getattr(a, table), name), getattr(getattr(b, table), name),
                                          err_msg=f"{table}.{name}")


def test_particles_match_the_dump(bed):
    snapshot, mass = bed
    step, cols = read_dump_frame(BED)
    assert list_liggghts_frames(BED) == [(0, STEPS, 300)]
    assert step == snapshot.step == STEPS and snapshot.index == 0 and snapshot.phase == "liggghts"
    assert snapshot.time == pytest.approx(STEPS * 1e-5)
    assert snapshot.id.dtype == np.int64 and snapshot.species.dtype == np.int32
    np.testing.assert_array_equal(snapshot.id, np.sort(cols["id"].astype(np.int64)))
    np.testing.assert_array_equal(snapshot.id, np.arange(1, 301))
    order = np.argsort(cols["id"])
    np.testing.assert_array_equal(snapshot.species, cols["type"][order] - 1)
    np.testing.assert_array_equal(snapshot.radius, cols["radius"][order])
    np.testing.assert_array_equal(mass, cols["mass"][order])
    np.testing.assert_array_equal(snapshot.position, np.c_[cols["x"], cols["y"], cols["z"]][order])
    np.testing.assert_array_equal(snapshot.angular_velocity, np.c_[cols["omegax"], cols["omegay"], cols["omegaz"]][order])
    np.testing.assert_array_equal(snapshot.orientation, np.tile([1.0, 0, 0, 0], (300, 1)))
    # 4 species, radius and mass of steel (7520 kg/m^3) per species
    assert sorted(set(snapshot.radius)) == [0.004, 0.005, 0.0065, 0.0078]
    np.testing.assert_allclose(mass, 7520 * 4 / 3 * math.pi * snapshot.radius**3, rtol=1e-5)
    by_radius, _ = read_liggghts(BED, species="radius")
    np.testing.assert_array_equal(by_radius.species, snapshot.species)   # type i has the i-th radius
    assert read_liggghts(BED)[0].time == STEPS                           # no time step given: time = step


def test_species_of_a_single_type_bed_come_from_the_radii(bed, tmp_path):
    def one_type(v):
        return v[:1] + ["1"] + v[2:]
    path = _rewrite(BED, tmp_path / "bed.dump", rows=one_type)
    auto, _ = read_liggghts(path)
    np.testing.assert_array_equal(auto.species, bed[0].species)
    np.testing.assert_array_equal(read_liggghts(path, species="type")[0].species, 0)


def test_contacts_are_well_formed(bed):
    snapshot, _ = bed
    c, w = snapshot.contacts, snapshot.wall_contacts
    assert len(c.pair) == list_liggghts_frames(PAIRS)[0][2] == 629
    assert len(w.pair) == list_liggghts_frames(WALLS)[0][2] == 147
    assert c.pair.dtype == np.int64 and w.pair.dtype == np.int64
    assert np.isin(c.pair, snapshot.id).all() and np.isin(w.pair[:, 0], snapshot.id).all()
    assert (c.pair[:, 0] < c.pair[:, 1]).all()
    assert len(np.unique(c.pair, axis=0)) == len(c.pair)
    assert set(w.pair[:, 1]) == {0, 1}                     # 0 cylinder, 1 bottom plate
    for table in (c, w):
        for name in ("force", "point", "overlap"):
            assert np.isfinite(getattr(table, name)).all()
        assert (table.overlap > 0).all() and (table.overlap < 1e-4).all()
        np.testing.assert_array_equal(table.spring, 0.0)
        keys = table.pair[:, 0] * 10**6 + table.pair[:, 1]
        assert (np.diff(keys) >= 0).all()                   # sorted like siloflow's own snapshots


def test_settled_bed_is_in_static_balance(bed):
    """Σ contact forces on each particle = m g e_z, within what the residual motion allows.

    A particle vibrating on its contacts with speed v at angular frequency ω is out of balance
    by m ω v. ω = sqrt(k_n/m*) of LIGGGHTS' Hooke model (k_n from Y, ν, the characteristic
    velocity) is largest for two of the smallest spheres; the residual kinetic energy gives
    v_rms = sqrt(2 KE / M). The tolerance ω v_rms (about 0.1 g here) is a bound: the measured
    imbalance is below 1e-3 m g. A sign error or a missed contact gives O(m g).
    """
    snapshot, mass = bed
    residual = _contact_sum(snapshot) - np.outer(mass, [0.0, 0.0, G])
    ke = 0.5 * np.sum(mass[:, None] * snapshot.velocity**2)
    v_rms = math.sqrt(2 * ke / mass.sum())
    assert 0 < ke < 1e-7                                   # nearly static (J)

    youngs, poisson, v_char = 5e7, 0.3, 1.0                # in.bed
    r = snapshot.radius.min()
    m = mass[snapshot.radius == r][0]
    r_eff, m_eff, y_eff = r / 2, m / 2, youngs / (2 * (1 - poisson**2))
    k_n = 16 / 15 * math.sqrt(r_eff) * y_eff * (15 * m_eff * v_char**2 / (16 * math.sqrt(r_eff) * y_eff)) ** 0.2
    omega = math.sqrt(k_n / m_eff)
    a_tol = omega * v_rms
    assert a_tol < 0.2 * G                                 # the bound is meaningful

    weight = mass.sum() * G
    assert np.linalg.norm(residual.sum(axis=0)) < a_tol * mass.sum() / math.sqrt(mass.size)
    assert _contact_sum(snapshot).sum(axis=0)[2] == pytest.approx(weight, rel=1e-3)
    per_particle = np.linalg.norm(residual, axis=1) / mass
    assert np.mean(per_particle < a_tol) >= 0.95
    assert np.mean(per_particle < 1e-2 * G) >= 0.95        # what it actually is

    # Newton exactly: contact forces + gravity = the net force LIGGGHTS dumped (fx fy fz),
    # to the 6 significant digits of the dump
    _, cols = read_dump_frame(BED)
    order = np.argsort(cols["id"])
    net = np.c_[cols["fx"], cols["fy"], cols["fz"]][order]
    c, w = snapshot.contacts, snapshot.wall_contacts
    size = np.zeros(mass.size)
    for ids, force in ((c.pair[:, 0], c.force), (c.pair[:, 1], c.force), (w.pair[:, 0], w.force)):
        np.add.at(size, np.searchsorted(snapshot.id, ids), np.linalg.norm(force, axis=1))
    assert (np.linalg.norm(residual - net, axis=1) <= 2e-5 * (size + mass * G)).all()


def test_force_sign_convention_wrong_sign_breaks_balance(bed):
    """The force column is the force on atom 1: read as the force on atom 2 the bed is far off balance."""
    snapshot, mass = bed
    c = snapshot.contacts
    wrong = _contact_sum(snapshot)
    np.add.at(wrong, np.searchsorted(snapshot.id, c.pair[:, 0]), -2 * c.force)
    np.add.at(wrong, np.searchsorted(snapshot.id, c.pair[:, 1]), 2 * c.force)
    off = np.linalg.norm(wrong - np.outer(mass, [0, 0, G]), axis=1) / (mass * G)
    assert np.median(off) > 1


def test_contact_points_lie_between_the_centres(bed):
    snapshot, _ = bed
    x, r = snapshot.position, snapshot.radius
    c = snapshot.contacts
    i, j = np.searchsorted(snapshot.id, c.pair[:, 0]), np.searchsorted(snapshot.id, c.pair[:, 1])
    branch = x[j] - x[i]
    d = np.linalg.norm(branch, axis=1)
    t = np.sum((c.point - x[i]) * branch, axis=1) / d**2
    off = np.linalg.norm(c.point - x[i] - t[:, None] * branch, axis=1)
    assert ((t > 0) & (t < 1)).all() and (off < 1e-6).all()
    # LIGGGHTS' point is the radius-weighted one, at r_i d / (r_i + r_j) from x_i
    np.testing.assert_allclose(t * d, r[i] * d / (r[i] + r[j]), atol=1e-6)
    np.testing.assert_allclose(c.overlap, r[i] + r[j] - d, atol=1e-6)
    # walls: the point is on the wall surface, r - overlap from the centre
    w = snapshot.wall_contacts
    k = np.searchsorted(snapshot.id, w.pair[:, 0])
    np.testing.assert_allclose(np.linalg.norm(x[k] - w.point, axis=1), r[k] - w.overlap, atol=1e-6)
    plate = w.pair[:, 1] == 1
    np.testing.assert_allclose(w.point[plate, 2], 0.0, atol=1e-9)
    rho = np.hypot(w.point[~plate, 0], w.point[~plate, 1])
    assert ((rho > 0.05 * math.cos(math.pi / 72) - 1e-6) & (rho < 0.05 + 1e-6)).all()   # 72-facet cylinder
    # the wall pushes the particle away from the wall
    assert (np.sum(w.force * (x[k] - w.point), axis=1) > 0).all()


def test_columns_in_another_order_give_the_same_snapshot(bed, tmp_path):
    rng = np.random.default_rng(1)
    copies = []
    for src in (BED, PAIRS, WALLS):
        _, names = _table(_lines(src))
        copies.append(_rewrite(src, tmp_path / src.name, columns=[names[p] for p in rng.permutation(len(names))]))
    other, mass = read_liggghts(*copies, timestep=1e-5)
    _same(other, bed[0])
    np.testing.assert_array_equal(mass, bed[1])
    explicit, _ = read_liggghts(*copies, timestep=1e-5, pair_keywords=PAIR_KEYWORDS,
                               wall_keywords=WALL_KEYWORDS.split())
    _same(explicit, bed[0])


def test_pairs_written_the_other_way_round_give_the_same_contacts(bed, tmp_path):
    """Atom 1 and atom 2 exchanged (and the force negated, as LIGGGHTS would write it)."""
    def swap(v):
        force = [repr(-float(f)) if float(f) != 0 else f for f in v[9:12]]
        return v[3:6] + v[0:3] + [v[7], v[6], v[8]] + force + v[12:]
    pairs = _rewrite(PAIRS, tmp_path / "pairs.dump", rows=swap)
    other, _ = read_liggghts(BED, pairs, WALLS, timestep=1e-5)
    _same(other, bed[0])


def test_contact_point_computed_when_not_dumped(bed, tmp_path):
    """Without contactPoint the point is x_i + (r_i - overlap/2) n_ij (siloflow's rule)."""
    pairs = _rewrite(PAIRS, tmp_path / "pairs.dump", columns=[f"c_pg[{k}]" for k in range(1, 14)])
    snapshot, _ = read_liggghts(BED, pairs)
    c, ref = snapshot.contacts, bed[0].contacts
    np.testing.assert_array_equal(c.pair, ref.pair)
    np.testing.assert_array_equal(c.force, ref.force)
    x, r = snapshot.position, snapshot.radius
    i, j = np.searchsorted(snapshot.id, c.pair[:, 0]), np.searchsorted(snapshot.id, c.pair[:, 1])
    n = (x[j] - x[i]) / np.linalg.norm(x[j] - x[i], axis=1, keepdims=True)
    np.testing.assert_allclose(c.point, x[i] + (r[i] - c.overlap / 2)[:, None] * n, atol=1e-12)
    shift = np.abs(r[i] - r[j]) * c.overlap / (2 * (r[i] + r[j]))    # from LIGGGHTS' radius-weighted point
    assert (np.linalg.norm(c.point - ref.point, axis=1) <= shift + 1e-6).all()


def test_wall_point_computed_when_pos_not_dumped(bed, tmp_path):
    walls = _rewrite(WALLS, tmp_path / "walls.dump", columns=[f"c_wg[{k}]" for k in range(7, 14)],
                     rename={f"c_wg[{k}]": f"c_wg[{k - 6}]" for k in range(7, 14)})
    snapshot, _ = read_liggghts(BED, None, walls, wall_keywords="id force delta")
    w, ref = snapshot.wall_contacts, bed[0].wall_contacts
    np.testing.assert_array_equal(w.pair, ref.pair)
    np.testing.assert_array_equal(w.overlap, ref.overlap)
    # along the total force, not the normal: off by at most the friction angle (mu = 0.5)
    x = snapshot.position[np.searchsorted(snapshot.id, w.pair[:, 0])]
    r = snapshot.radius[np.searchsorted(snapshot.id, w.pair[:, 0])]
    np.testing.assert_allclose(np.linalg.norm(x - w.point, axis=1), r - w.overlap, rtol=1e-12)
    assert (np.linalg.norm(w.point - ref.point, axis=1) <= 2 * np.sin(np.arctan(0.5) / 2) * r + 1e-6).all()


def test_several_frames_and_empty_frames(bed, tmp_path):
    copies = []
    for src, kind in ((BED, "ATOMS"), (PAIRS, "ENTRIES"), (WALLS, "ENTRIES")):
        lines = _lines(src)
        k, _ = _table(lines)
        empty = ["ITEM: TIMESTEP", "0", f"ITEM: NUMBER OF {kind}", "0"] + lines[4:k + 1]
        copies.append(_write(tmp_path / src.name, empty + lines))
    assert list_liggghts_frames(copies[0]) == [(0, 0, 0), (1, STEPS, 300)]
    assert list_liggghts_frames(copies[1]) == [(0, 0, 0), (1, STEPS, 629)]
    first, mass = read_liggghts(*copies, frame=0)
    assert first.index == 0 and first.step == 0 and first.id.shape == (0,) and mass.shape == (0,)
    assert first.position.shape == (0, 3) and first.orientation.shape == (0, 4)
    assert first.contacts.pair.shape == (0, 2) and first.wall_contacts.force.shape == (0, 3)
    last, _ = read_liggghts(*copies, timestep=1e-5)
    assert last.index == 1
    _same(last, bed[0])
    with pytest.raises(ValueError, match="out of range"):
        read_liggghts(copies[0], frame=2)
    # a contact file without the particle frame's step
    with pytest.raises(ValueError, match="no frame at step 0"):
        read_liggghts(copies[0], PAIRS, frame=0)


@pytest.mark.parametrize("column", ["id", "x", "z", "radius", "mass"])
def test_missing_column_is_a_one_line_error(tmp_path, column):
    _, names = _table(_lines(BED))
    path = _rewrite(BED, tmp_path / "bed.dump", columns=[n for n in names if n != column])
    with pytest.raises(ValueError) as info:
        read_liggghts(path)
    message = str(info.value)
    assert "\n" not in message and f"'{column}'" in message and str(path) in message


def _set(column, value, row=0):
    """A row transform for :func:`_rewrite` that sets ``column`` of atom row ``row`` to ``value``."""
    _, names = _table(_lines(BED))
    counter = iter(range(10**9))

    def transform(values):
        if next(counter) == row:
            values[names.index(column)] = value
        return values
    return transform


@pytest.mark.parametrize("column, value, says", [
    ("vx", "inf", "the velocity [inf"), ("x", "nan", "the position [nan"), ("omegaz", "-inf", "angular velocity"),
    ("mass", "0", "the mass 0.0; it must be positive"), ("radius", "-0.004", "the radius -0.004; it must be positive"),
    ("id", "nan", "a particle id is nan")])
def test_values_that_are_not_a_particle_are_refused(tmp_path, column, value, says):
    path = _rewrite(BED, tmp_path / "bed.dump", rows=_set(column, value))
    with pytest.raises(ValueError) as info:
        read_liggghts(path)
    message = str(info.value)
    assert "\n" not in message and says in message and str(path) in message


def test_a_velocity_without_all_its_components_is_refused(tmp_path):
    _, names = _table(_lines(BED))
    path = _rewrite(BED, tmp_path / "bed.dump", columns=[n for n in names if n != "vx"])
    with pytest.raises(ValueError, match="has the column.s. vy vz but not vx"):
        read_liggghts(path)


def test_a_step_twice_and_a_time_step_not_positive_are_refused(tmp_path):
    twice = _write(tmp_path / "twice.dump", _lines(BED) + _lines(BED))
    with pytest.raises(ValueError, match=f"step {STEPS} appears in two frames"):
        list_liggghts_frames(twice)
    for timestep in (0.0, -1e-5, math.nan, math.inf):
        with pytest.raises(ValueError, match="time step must be a positive"):
            read_liggghts(BED, timestep=timestep)


def test_missing_local_column_is_a_one_line_error(tmp_path):
    pairs = _rewrite(PAIRS, tmp_path / "pairs.dump", columns=[f"c_pg[{k}]" for k in range(1, 17) if k != 11])
    with pytest.raises(ValueError) as info:
        read_liggghts(BED, pairs, pair_keywords=PAIR_KEYWORDS)
    message = str(info.value)
    assert "\n" not in message and "c_pg[11]" in message and str(pairs) in message


def test_keywords_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="beyond"):
        read_liggghts(BED, PAIRS, pair_keywords="id force")
    with pytest.raises(ValueError, match="unknown"):
        read_liggghts(BED, PAIRS, pair_keywords="pos id force overlap")
