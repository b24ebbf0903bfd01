"""What pyproject.toml cannot say: the optional compiled physics and where the shipped infants come from.

The package's one compiled part, optional, is the physics' stepping loop
(imagery/world/_stepping.c).  The shipped infants live in the repository's top-level
``checkpoints/`` and are installed as the package ``imagery.checkpoints`` (package
data, so a plain ``pip install .`` carries them); ``imagery.shipped.FOLDER`` finds
them in either place.  Everything else is in pyproject.toml.

Without a C compiler the install still succeeds and the table steps its scenes with
the reference loop in Python (same results, slower): ``imagery.world.COMPILED``
says which one runs.
"""

from setuptools import Extension, find_namespace_packages, setup
from setuptools.command.build_ext import build_ext


class _BuildExt(build_ext):
    """No fused multiply-adds: the compiled loop must round as Python and numpy do."""

    def build_extensions(self):
        flags = ["/fp:precise"] if self.compiler.compiler_type == "msvc" else ["-O2", "-ffp-contract=off"]
        for extension in self.extensions:
            extension.extra_compile_args = flags
        super().build_extensions()


setup(
    # pyproject.toml cannot add a package that lives outside the package's folder.
    packages=find_namespace_packages(include=["imagery*"]) + ["imagery.checkpoints"],
    package_dir={"imagery.checkpoints": "checkpoints"},
    ext_modules=[Extension("imagery.world._stepping", ["imagery/world/_stepping.c"], optional=True)],
    cmdclass={"build_ext": _BuildExt},
)
