"""Append-only CSV logs (one row per step or per evaluation) that survive a resume."""
import csv
import os
from typing import Dict, Sequence


class CsvLog:
    """Rows with fixed ``columns`` appended to ``path``; the header is written once.

    A log begun with the first columns only (by a version before the later ones existed) keeps
    its header: the rows appended to it have those columns. Any other header raises.
    """

    def __init__(self, path: str, columns: Sequence[str]):
        self.path = path
        self.columns = list(columns)
        self.written = self.columns  # the columns of the file's header
        if not os.path.exists(path) or os.path.getsize(path) == 0:
            with open(path, 'w', newline='') as f:
                csv.writer(f).writerow(self.columns)
            return
        with open(path, newline='') as f:
            header = next(csv.reader(f))
        if header != self.columns[:len(header)]:
            raise ValueError(f'{path} has the columns {header}, not the first ones of '
                             f'{self.columns}: it is not a log of this kind')
        self.written = header

    def write(self, row: Dict) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f'{self.path}: unknown columns {sorted(unknown)}')
        with open(self.path, 'a', newline='') as f:
            csv.writer(f).writerow([row.get(c, '') for c in self.written])


def read_csv(path: str):
    """The rows of a CSV log as dicts of strings."""
    with open(path, newline='') as f:
        return list(csv.DictReader(f))
