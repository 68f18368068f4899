"""A study's table, kept as its rows arrive: ``results.csv`` and ``results.parquet``.

Each row is appended to the CSV and flushed the moment its flight ends, so a study stopped by
Ctrl-C, a lost driver or a full disk keeps every row it had. The Parquet file (through
``pyarrow``) is the same table written whole, atomically (a temporary file renamed), at most
every ``parquet_every_s`` and when the table is closed, sorted by run; without ``pyarrow`` there
is only the CSV, said once. :meth:`StudyTable.rows` reads the CSV back with its types (bool, int,
float, None for an empty cell), which is how ``--resume`` finds the runs already done.
"""

from __future__ import annotations

import csv
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable

__all__ = ["StudyTable", "read_csv"]

log = logging.getLogger("ibvs_sitl.study_table")


def _typed(text: str) -> Any:
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_csv(path: Path) -> list[dict]:
    """The rows of a study's CSV, typed (a torn last line, from a study killed mid-write, dropped)."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return [{k: _typed(v) for k, v in row.items()} for row in reader if None not in row.values() and None not in row]


class StudyTable:
    """The table in ``folder`` with ``columns``; the rows already in its CSV for which ``keep``
    is true stay (``--resume`` drops the failed ones, to fly them again)."""

    def __init__(self, folder: Path, columns: tuple[str, ...], keep: Callable[[dict], bool] = lambda row: True,
                 parquet_every_s: float = 10.0):
        self.csv_path, self.parquet_path = folder / "results.csv", folder / "results.parquet"
        self.columns, self.parquet_every_s = columns, parquet_every_s
        self._rows = [row for row in read_csv(self.csv_path) if keep(row)]
        if self._rows and tuple(self._rows[0]) != columns:
            raise ValueError(f"{self.csv_path} has the columns {list(self._rows[0])}, this study {list(columns)}")
        self._rewrite_csv()  # drops a torn last line
        self._file = open(self.csv_path, "a", newline="")
        self._writer = csv.DictWriter(self._file, columns)
        self._parquet_at = 0.0
        self._pyarrow_missing = False

    def rows(self) -> list[dict]:
        return list(self._rows)

    def append(self, row: dict) -> None:
        self._rows.append(row)
        self._writer.writerow(row)
        self._file.flush()
        if time.monotonic() - self._parquet_at >= self.parquet_every_s:
            self.write_parquet()

    def close(self) -> None:
        """The CSV sorted by run, and the Parquet file, both complete."""
        self._file.close()
        self._rewrite_csv()
        self.write_parquet()

    def sorted_rows(self) -> list[dict]:
        return sorted(self._rows, key=lambda r: r["run"])

    def _rewrite_csv(self) -> None:
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(self.sorted_rows())
        os.replace(tmp, self.csv_path)

    def write_parquet(self) -> None:
        self._parquet_at = time.monotonic()
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            if not self._pyarrow_missing:
                log.warning("no pyarrow here: the table is results.csv only (pip install 'ibvs-companion[cluster]')")
            self._pyarrow_missing = True
            return
        rows = self.sorted_rows()
        schema = _schema(pa, self.columns, rows)
        table = pa.table({f.name: [v if v is None or f.type != pa.string() else str(v) for v in (r[f.name] for r in rows)]
                          for f in schema}, schema=schema)
        tmp = self.parquet_path.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.parquet_path)


_KNOWN = {"run": "int", "seed": "int", "case": "str", "error": "str", "command": "str", "converged": "bool",
          "diverged": "bool", **{name: "float" for name in (
              "start_x_m", "start_y_m", "start_z_m", "start_offset_m", "gain_scale", "convergence_time_s",
              "final_position_error_m", "final_yaw_error_rad", "max_tilt_rad", "residual_p2p_m")}}
"""The types of a study's own columns (:data:`ibvs_sitl.study.COLUMNS`), whatever their values."""


def _schema(pa, columns: tuple[str, ...], rows: list[dict]):
    """One type per column: the study's own columns' fixed, a grid key's from its values (ints and
    floats: float; anything else, lists among them: a string)."""
    fields = []
    for name in columns:
        kinds = {type(r[name]) for r in rows if r[name] is not None}
        known = _KNOWN.get(name)
        if known is not None:
            kind = {"int": pa.int64(), "str": pa.string(), "bool": pa.bool_(), "float": pa.float64()}[known]
        elif kinds and kinds <= {bool}:
            kind = pa.bool_()
        elif kinds <= {int}:
            kind = pa.int64()
        elif kinds <= {int, float}:
            kind = pa.float64()
        else:
            kind = pa.string()
        fields.append(pa.field(name, kind))
    return pa.schema(fields)
