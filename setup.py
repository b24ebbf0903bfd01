"""The package's one compiled part, optional: the physics' stepping loop (imagery/world/_stepping.c).

Everything else is in pyproject.toml.  Without a C compiler the install still succeeds
and the table steps its scenes with the reference loop in Python (same results, slower):
``imagery.world.physics.COMPILED`` says which one runs.
"""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class _BuildExt(build_ext):
    """No fused multiply-adds: the compiled loop must round as Python and numpy do."""

    def build_extensions(self):
        flags = ["/fp:precise"] if self.compiler.compiler_type == "msvc" else ["-O2", "-ffp-contract=off"]
        for extension in self.extensions:
            extension.extra_compile_args = flags
        super().build_extensions()


setup(
    ext_modules=[Extension("imagery.world._stepping", ["imagery/world/_stepping.c"], optional=True)],
    cmdclass={"build_ext": _BuildExt},
)
