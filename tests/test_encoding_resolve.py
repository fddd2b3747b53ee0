"""`dynamics.encoding.resolve_encoding`: the encoding / angle_dims resolution that `EMDN` and `GP` share."""

import numpy as np
import pytest

from dynamics.encoding import StateCoding, encoding_to_dict, resolve_encoding


def test_angle_dims_left_empty_are_the_encodings():
    enc = StateCoding(3, 1, (2,))
    assert resolve_encoding(enc, 3, 1, (), cast_int=False) == (enc, (2,))
    assert resolve_encoding(encoding_to_dict(enc), 3, 1, [], cast_int=True) == (enc, (2,))


def test_without_an_encoding_angle_dims_are_cast_only_when_asked():
    enc, angles = resolve_encoding(None, 3, 1, [np.int64(2)], cast_int=True)
    assert enc is None and angles == (2,) and type(angles[0]) is int
    enc, angles = resolve_encoding(None, 3, 1, [np.int64(2)], cast_int=False)
    assert enc is None and angles == (2,) and type(angles[0]) is np.int64  # EMDN's check_int casts later


def test_mismatches_are_refused_with_their_messages():
    enc = StateCoding(3, 1, (2,))
    with pytest.raises(ValueError, match="encoding is for state_dim 3, action_dim 1; the model has 4, 1"):
        resolve_encoding(enc, 4, 1, (), cast_int=True)
    with pytest.raises(ValueError, match=r"angle_dims \(1,\) differ from the encoding's \(2,\)"):
        resolve_encoding(enc, 3, 1, (1,), cast_int=False)
    with pytest.raises(ValueError, match="must be a dynamics.encoding.Encoding or None, got object"):
        resolve_encoding(object(), 3, 1, (), cast_int=True)
