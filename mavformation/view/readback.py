"""What a recording holds, read back through rerun's chunk API (tests, `mavformation view`)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun.chunk as rrc

from mavformation.view import paths as P


@dataclass
class EntityContent:
    rows: int = 0  # temporal rows on the mission timeline
    non_empty: int = 0  # rows whose first data column has at least one instance
    static: bool = False
    t_s: list[float] = field(default_factory=list)
    values: list[object] = field(default_factory=list)  # first data column, row by row

    @property
    def t_range_s(self) -> tuple[float, float]:
        return (min(self.t_s), max(self.t_s)) if self.t_s else (float("nan"), float("nan"))


def read_recording(path: Path, *, values: bool = False) -> dict[str, EntityContent]:
    """Entity path (without the leading '/') -> its content. ``values``: keep the first data
    column's values (as Python objects) too."""
    out: dict[str, EntityContent] = defaultdict(EntityContent)
    for chunk in rrc.RrdReader(path).stream():
        e = out[chunk.entity_path.lstrip("/")]
        if chunk.is_static:
            e.static = True
            continue
        rb = chunk.to_record_batch()
        if P.TIMELINE not in rb.schema.names:
            continue
        names = [f.name for f in rb.schema if (f.metadata or {}).get(b"rerun:kind") == b"data"]
        t = rb.column(P.TIMELINE).cast("int64").to_numpy() * 1e-9
        e.rows += chunk.num_rows
        e.t_s.extend(t.tolist())
        if names:
            col = rb.column(names[0]).to_pylist()
            e.non_empty += sum(1 for v in col if v)
            if values:
                e.values.extend(col)
    for e in out.values():  # rows in time order (chunks may interleave)
        if e.values:
            idx = np.argsort(np.asarray(e.t_s), kind="stable")
            e.values = [e.values[k] for k in idx]
        e.t_s.sort()
    return dict(out)
