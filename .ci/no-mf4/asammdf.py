"""Stands in for asammdf inside the SocketCAN VM (.ci/run puts it first on PYTHONPATH).

python-can imports asammdf, if installed, on ``import can`` (for MF4). Under the VM's
software emulation that import takes minutes per program, and a rehearsal's programs
need no MF4, so there python-can is told asammdf is absent, as it would be.
"""

raise ImportError("asammdf is not used inside the SocketCAN VM")
