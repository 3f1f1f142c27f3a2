"""Stands in for asammdf in the test suite's child processes and inside the SocketCAN VM.

python-can imports asammdf, if installed, on ``import can`` (for MF4): 0.6 s per child
process here, minutes per program under the VM's emulation. A plain install has no
asammdf (it is a test extra), so children run as a user's do; the tests that read or
write MF4 in a child ask for ``children_with_asammdf`` (tests/conftest.py).
"""

raise ImportError("asammdf is left out of this process (tests/without_asammdf)")
