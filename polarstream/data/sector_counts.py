"""The sector counts a sweep may be split into (torch-free: the command line offers them)."""

SECTOR_COUNTS = (1, 2, 4, 8, 16, 32)
