"""Encoding of transmissibility points on std_msgs/Float64MultiArray.

- ``/transmissibility/point``: one point; ``layout.dim[0]`` label = comma-joined CURVE_COLUMNS, size = number
  of columns; ``data`` = the values in that order.
- ``/transmissibility/curve``: rows x columns; ``dim[0]`` label "points" (size = rows, stride = rows*cols),
  ``dim[1]`` label = comma-joined CURVE_COLUMNS (size = stride = cols); row-major ``data``.
"""

from __future__ import annotations

from collections.abc import Sequence

from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from airdamper_rig.contract import CURVE_COLUMNS
from airdamper_rig.estimation.curve import TransmissibilityPoint

COLUMNS_LABEL = ",".join(CURVE_COLUMNS)


def point_to_msg(point: TransmissibilityPoint) -> Float64MultiArray:
    """One point as a 1-D array labelled with the column names."""
    n = len(CURVE_COLUMNS)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=COLUMNS_LABEL, size=n, stride=n)]
    msg.data = list(point.as_row().values())
    return msg


def curve_to_msg(points: Sequence[TransmissibilityPoint]) -> Float64MultiArray:
    """All points as a rows x columns array."""
    n = len(CURVE_COLUMNS)
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label="points", size=len(points), stride=len(points) * n),
        MultiArrayDimension(label=COLUMNS_LABEL, size=n, stride=n),
    ]
    msg.data = [v for p in points for v in p.as_row().values()]
    return msg


def msg_to_rows(msg: Float64MultiArray) -> list[dict[str, float]]:
    """Decode either layout to rows of column -> value; a malformed layout raises ValueError saying why."""
    dims = list(msg.layout.dim)
    if len(dims) == 1:
        columns, n_rows = dims[0].label.split(","), 1
    elif len(dims) == 2 and dims[0].label == "points":
        columns, n_rows = dims[1].label.split(","), int(dims[0].size)
    else:
        raise ValueError(f"not a transmissibility layout: {[d.label for d in dims]}")
    data = list(msg.data)
    if len(data) != n_rows * len(columns):
        raise ValueError(f"layout says {n_rows} x {len(columns)} values, message has {len(data)}")
    n = len(columns)
    return [dict(zip(columns, data[i * n : (i + 1) * n], strict=True)) for i in range(n_rows)]
