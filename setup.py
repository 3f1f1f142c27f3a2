"""Install the layout's top-level folders as subpackages of one import package.

The folders stay where the design card puts them (``dbc/``, ``firmware/``, ``bus/``,
``ugv/``, ``tools/``), but they install as ``wsan_nav.dbc``, ``wsan_nav.firmware``, ...
so that no other distribution's ``tools`` or ``dbc`` can replace them and no working
directory's ``bus/`` can shadow them. Subpackages are found, not listed: a new one
cannot be left out of the wheel. Editable installs (setuptools' editable finder) map
the folders in place and leave ``wsan_nav`` a namespace (PEP 420); a wheel makes it a
regular package, so a ``wsan_nav/`` folder in some working directory cannot join it,
and records the commit it was built from, which results then carry (a wheel has no
checkout to ask).
"""

import runpy
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_py import build_py

LAYOUT = ("dbc", "firmware", "bus", "ugv", "tools")
FOUND = find_packages(include=[f"{top}{tail}" for top in LAYOUT for tail in ("", ".*")])
HERE = Path(__file__).resolve().parent


class BuildPy(build_py):
    """``build_py`` that also writes ``wsan_nav/__init__.py`` for a wheel."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        provenance = runpy.run_path(str(HERE / "tools" / "provenance.py"))
        commit = provenance["_checkout_commit"](HERE)
        package = Path(self.build_lib) / "wsan_nav"
        package.mkdir(parents=True, exist_ok=True)
        (package / "__init__.py").write_text(
            '"""wsan-nav, installed from a wheel (see the project\'s README)."""\n\n'
            "#: the git commit the wheel was built from (None: not built from a checkout)\n"
            f"BUILD_COMMIT = {commit!r}\n",
            encoding="utf-8",
        )


setup(
    packages=[f"wsan_nav.{package}" for package in FOUND],
    package_dir={f"wsan_nav.{top}": top for top in LAYOUT},
    cmdclass={"build_py": BuildPy},
)
