"""vehicle.prior's readers: a bad file is a ConfigError whose field is the file (its problem says it once)."""

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.vehicle.prior import load_oracle_topic_map, load_prior_map


@pytest.mark.parametrize("read", ["world", "prior"])
@pytest.mark.parametrize("content", [None, b"PK\x03\x04 not a zip", "wrong keys"])
def test_a_bad_file_is_a_config_error_naming_the_file(tmp_path, read, content):
    path = tmp_path / "bad.npz"
    if content == "wrong keys":
        np.savez(path, other=np.zeros(2))
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError) as caught:
        if read == "world":
            load_oracle_topic_map(path)
        else:
            load_prior_map(path, shape=(4, 4), cell_size_m=1.0)
    assert caught.value.field == str(path)
    assert str(path) not in caught.value.problem  # named once, as the field
