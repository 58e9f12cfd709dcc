"""One length syntax for every length option of the command line: a number with an optional unit,
m, mm or rb (r_b); a bare number keeps the unit its option always had."""

from pathlib import Path
from types import SimpleNamespace

import pytest

import siloflow.cg
from siloflow.cg import open_liggghts
from siloflow.cli import _plan, main, parse_length, parser

LIGGGHTS_BED = Path(__file__).parent / "data" / "liggghts" / "bed.dump"
R_B = 0.0078125  # r_b for the parsing tests (1/128 m)

# (option, the argv before it, the bare unit, how the parsed value is read: m or rb)
OPTIONS = [
    ("--width", ["cg", "SRC"], "m"),
    ("--spacing", ["cg", "SRC", "--width", "1rb"], "m"),
    ("--cylinder-radius", ["cg", "SRC", "--width", "1rb"], "m"),
    ("--apertures", ["reproduce", "--out", "OUT"], "rb"),
    ("--widths", ["reproduce", "--out", "OUT"], "rb"),
]

# the same length, 0.5 r_b, in every unit
SAME = {"m": "0.00390625m", "mm": "3.90625mm", "rb": "0.5rb", "r_b": "0.5r_b", "bare m": "0.00390625", "bare rb": "0.5"}


def parsed(option: str, before: list[str], value: str):
    args = parser().parse_args([*before, f"{option}={value}"])
    value = getattr(args, option.lstrip("-").replace("-", "_"))
    return value if isinstance(value, list) else [value]


@pytest.mark.parametrize("unit", ["m", "mm", "rb", "r_b"])
@pytest.mark.parametrize("option, before, bare", OPTIONS, ids=[o[0] for o in OPTIONS])
def test_each_unit_gives_what_the_bare_number_gives(option, before, bare, unit):
    """0.5 r_b in m, mm or rb is the bare 0.5 r_b of the option, in metres and in r_b."""
    (reference,) = parsed(option, before, SAME[f"bare {bare}"])
    (length,) = parsed(option, before, SAME[unit])
    assert length.metres(R_B) == pytest.approx(reference.metres(R_B), rel=1e-14) == pytest.approx(R_B / 2)
    assert length.radii(R_B) == reference.radii(R_B) == 0.5


@pytest.mark.parametrize("option, before, bare", OPTIONS, ids=[o[0] for o in OPTIONS])
def test_the_bare_unit_is_the_one_the_option_always_had(option, before, bare):
    (length,) = parsed(option, before, "4")
    assert length.unit == bare and length.number == 4.0
    assert (length.metres(R_B) == 4.0) if bare == "m" else (length.radii(R_B) == 4.0)


def test_comma_lists_and_exact_conversions():
    lengths = parsed("--apertures", ["reproduce", "--out", "OUT"], "4, 35.15625mm,0.03515625m ,4.5rb")
    assert [x.radii(R_B) for x in lengths] == [4.0, 4.5, 4.5, 4.5]
    assert [x.radii(0.0078) for x in parsed("--widths", ["reproduce", "--out", "OUT"], "7.8mm,0.0078m,1rb,1")] == \
        [1.0] * 4  # metres over r_b to 12 digits: no 1.0000000000000002
    assert parse_length("7.8mm", 1.0) == 0.0078 and parse_length("4e-3m", 1.0) == 0.004
    assert parse_length("0.5rb", 0.01) == pytest.approx(0.005)


@pytest.mark.parametrize("option, before, bare", OPTIONS, ids=[o[0] for o in OPTIONS])
def test_rb_without_r_b_is_refused_naming_option_and_value(option, before, bare):
    (length,) = parsed(option, before, "0.5rb")
    with pytest.raises(ValueError, match=rf"^{option} '0.5rb': r_b is not known here: give it in m or mm$"):
        length.metres(None)
    (length,) = parsed(option, before, "4mm")
    with pytest.raises(ValueError, match=rf"^{option} '4mm': r_b is not known here"):
        length.radii(None)


BAD = [("2pc", "the unit 'pc' is not m, mm or rb"), ("2 parsecs", "the unit 'parsecs'"), ("wide", "not a length in"),
       ("nan", "not a length in"), ("0", "not a positive, finite length"), ("-1mm", "not a positive, finite length"),
       ("1e999", "not a positive, finite length"), ("", "not a length in"), ("4,", "not a length in")]


@pytest.mark.parametrize("value, says", BAD, ids=[b[0] or "empty" for b in BAD])
@pytest.mark.parametrize("option, before, bare", OPTIONS, ids=[o[0] for o in OPTIONS])
def test_bad_lengths_are_one_line_naming_option_and_value(option, before, bare, value, says, tmp_path, capsys):
    argv = [tmp_path / "nothing" if a in ("SRC", "OUT") else a for a in before]
    capsys.readouterr()
    assert main([*map(str, argv), option, value]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"siloflow: error: {option} {value!r}: ") and says in line, line
    if "," in value:  # the list item, named after the option's value
        assert "'' is not a length in r_b" in line if bare == "rb" else "not a length in metres" in line, line
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def coarse_graining(monkeypatch):
    """cg up to the coarse-graining, which is recorded instead of done (kernel width, spacing, silo radius)."""
    calls = []

    def record(source, kernel, grid, spacing, *args, **kw):
        calls.append((kernel.width, spacing, source.cylinder_radius))
        return SimpleNamespace(attrs={"grid": grid, "kernel": "k", "blocks": 1})

    monkeypatch.setattr(siloflow.cg, "coarse_grain_source", record)
    monkeypatch.setattr(siloflow.cg, "write_fields", lambda *args, **kw: None)
    return calls


def test_cg_takes_each_unit_in_metres_on_a_liggghts_dump(coarse_graining, tmp_path):
    """On a dump, r_b is its largest radius: --width, --spacing and --cylinder-radius in rb, mm
    and m come out as the bare metres."""
    r_b = open_liggghts(LIGGGHTS_BED).big_radius
    out = str(tmp_path / "f.nc")
    bare = ["--width", repr(r_b), "--spacing", repr(r_b / 2), "--cylinder-radius", repr(8 * r_b)]
    for argv in (bare, ["--width", "1rb", "--spacing", "0.5rb", "--cylinder-radius", "8rb"],
                 ["--width", f"{r_b * 1000!r}mm", "--spacing", f"{r_b * 500!r}mm", "--cylinder-radius",
                  f"{r_b * 8000!r}mm"],
                 ["--width", f"{r_b!r}m", "--spacing", f"{r_b / 2!r}m", "--cylinder-radius", f"{8 * r_b!r}m"]):
        assert main(["cg", str(LIGGGHTS_BED), *argv, "--out", out, "--plain"]) == 0, argv
    first = coarse_graining[0]
    assert first == pytest.approx((r_b, r_b / 2, 8 * r_b), rel=1e-14)
    for call in coarse_graining[1:]:
        assert call == pytest.approx(first, rel=1e-12)


def test_reproduce_takes_metres_in_r_b_of_the_plan():
    """--apertures and --widths in m or mm are divided by the plan's r_b (1/64 m in tiny)."""
    def plan(*argv):
        return _plan(parser().parse_args(["reproduce", "--out", "OUT", "--preset", "tiny", *argv]))

    reference = plan("--apertures", "4,4.5,7", "--widths", "0.5,1")
    assert reference.big_radius == 1 / 64
    for argv in (["--apertures", "4rb,4.5rb,7rb", "--widths", "0.5rb,1rb"],
                 ["--apertures", "62.5mm,70.3125mm,109.375mm", "--widths", "7.8125mm,15.625mm"],
                 ["--apertures", "0.0625m,0.0703125m,7rb", "--widths", "0.0078125m,1"]):
        got = plan(*argv)
        assert (got.apertures, got.widths) == (reference.apertures, reference.widths) == ([4.0, 4.5, 7.0], [0.5, 1.0])
    assert plan().apertures == plan("--widths", "0.5,1,2").apertures  # no length given: the preset's
