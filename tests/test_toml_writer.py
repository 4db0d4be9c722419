"""shoulder_ctrl.toml_writer: what it writes, tomllib reads back as the same data (an independent parser),
for every string character TOML forbids raw, nested tables inside lists of tables and non-finite numbers."""

import math
import tomllib

import numpy as np
from hypothesis import given, settings, strategies as st

from shoulder_ctrl.toml_writer import toml_text, toml_value

_scalars = st.one_of(st.booleans(), st.integers(-2 ** 63, 2 ** 63 - 1), st.floats(allow_nan=False),
                     st.text(max_size=30))
_keys = st.text(min_size=1, max_size=12)
_values = st.one_of(_scalars, st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4))
_tables = st.recursive(st.dictionaries(_keys, _values, max_size=4),
                       lambda inner: st.dictionaries(_keys, st.one_of(_values, inner, st.lists(inner, min_size=1, max_size=2)),
                                                     max_size=4), max_leaves=12)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(_tables)
def test_round_trip_through_tomllib(data):
    assert tomllib.loads(toml_text(data)) == data


def test_the_characters_toml_forbids_raw_and_non_finite_numbers():
    text = "".join(chr(c) for c in range(0, 0x20)) + '"\\\x7f é 😀'
    back = tomllib.loads(toml_text({"s": text, "k y": 1, "nan": math.nan, "inf": -math.inf,
                                    "a": np.array([1.5, 2.0]), "t": [{"u": 1, "sub": {"v": 2}}, {"u": 3}]}))
    assert back["s"] == text and back["k y"] == 1 and math.isnan(back["nan"]) and back["inf"] == -math.inf
    assert back["a"] == [1.5, 2.0] and back["t"] == [{"u": 1, "sub": {"v": 2}}, {"u": 3}]
    assert toml_value(0.1) == "0.1" and float(toml_value(1 / 3)) == 1 / 3      # full precision
