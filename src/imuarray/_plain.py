"""Plain JSON/YAML values from what users put in metadata: numpy arrays
become lists, numpy scalars Python numbers. Internal API of
:mod:`imuarray.calibration` (calibration files) and :mod:`imuarray.datasets`
(recordings), which both write user metadata.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plain"]


def plain(value, where, *, holder="a calibration file"):
    """``value`` as plain JSON types, recursively; a new object.

    Parameters
    ----------
    value : dict, list, tuple, ndarray, numpy scalar, str, int, float, bool or None
    where : str
        How the error message names ``value``, e.g. ``"metadata"``.
    holder : str, keyword-only
        What cannot hold a refused value, for the error message.

    Returns
    -------
    dict, list, str, int, float, bool or None
        Dicts keep their (str) keys, tuples and arrays become lists.

    Raises
    ------
    ValueError
        A dict key that is not a str, or a value of another type, named by
        its place inside ``value``.

    Examples
    --------
    >>> import numpy as np
    >>> plain({"seed": np.int64(3), "gain": np.array([1.0, 2.0]), "tag": ("a", None)}, "metadata")
    {'seed': 3, 'gain': [1.0, 2.0], 'tag': ['a', None]}
    >>> plain({"when": object}, "metadata")
    Traceback (most recent call last):
    ...
    ValueError: metadata['when'] is a type, which a calibration file cannot hold; store str, numbers, bools, lists or dicts in metadata
    """
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where} keys must be str; got {k!r}")
            out[k] = plain(v, f"{where}[{k!r}]", holder=holder)
        return out
    if isinstance(value, (list, tuple)):
        return [plain(v, f"{where}[{i}]", holder=holder) for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return plain(value.tolist(), where, holder=holder)
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ValueError(f"{where} is a {type(value).__name__}, which {holder} cannot "
                     f"hold; store str, numbers, bools, lists or dicts in metadata")
