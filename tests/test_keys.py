import pytest
import torch
from tensordict import TensorDict

from dipole_trl import keys
from dipole_trl.keys import validate_entry


def test_keys_are_declared_once_and_distinct():
    names = [n for n in keys.__all__ if n.endswith("_KEY")]
    values = [getattr(keys, n) for n in names]
    assert len(set(values)) == len(values)
    for n in names:
        assert (
            str(getattr(keys, n)[-1] if isinstance(getattr(keys, n), tuple) else getattr(keys, n))
            in keys.__doc__
        )


def test_validate_entry():
    td = TensorDict({keys.PROPRIO_KEY: torch.zeros(2, 3, 9)}, [2])
    assert validate_entry(td, keys.PROPRIO_KEY, trailing=(3, None)) == (2, 3, 9)
    with pytest.raises(ValueError, match=r"got shape \[2, 3, 9\], expected \[2, 4, \*\].*layout L"):
        validate_entry(td, keys.PROPRIO_KEY, trailing=(4, None), layout="L")
    with pytest.raises(TypeError, match="expected torch.uint8"):
        validate_entry(td, keys.PROPRIO_KEY, dtype=torch.uint8, trailing=(3, 9))
    with pytest.raises(
        KeyError,
        match=r"missing key \('observation', 'rgb'\); the input holds: \('observation', 'proprio'\)",
    ):
        validate_entry(td, keys.RGB_KEY)
