"""Install the layout's top-level folders as subpackages of one import package.

The folders stay where the design card puts them (``dbc/``, ``firmware/``, ``bus/``,
``ugv/``, ``tools/``), but they install as ``wsan_nav.dbc``, ``wsan_nav.firmware``, ...
so that no other distribution's ``tools`` or ``dbc`` can replace them and no working
directory's ``bus/`` can shadow them. Subpackages are found, not listed: a new one
cannot be left out of the wheel. ``wsan_nav`` itself is a namespace (PEP 420) made of
these five folders; wheels and editable installs (setuptools' editable finder) both
honour the mapping.
"""

from setuptools import find_packages, setup

LAYOUT = ("dbc", "firmware", "bus", "ugv", "tools")
FOUND = find_packages(include=[f"{top}{tail}" for top in LAYOUT for tail in ("", ".*")])

setup(
    packages=[f"wsan_nav.{package}" for package in FOUND],
    package_dir={f"wsan_nav.{top}": top for top in LAYOUT},
)
