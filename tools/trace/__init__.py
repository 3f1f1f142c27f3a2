"""Trace inspection: decode, statistics, independent verification, replay."""
