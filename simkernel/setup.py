"""Build the kobot_simkernel extension module (plain C, the CPython C API, nothing else).

The flags are part of the kernel's contract: its results must be the very doubles the
pure-Python simulator computes.  So no fast-math, no contraction of a * b + c into a fused
multiply-add (gcc contracts by default on aarch64, the robots' Raspberry Pis), and the
libm functions Python calls are called as functions, never expanded or merged by the
compiler (pow(x, 2.0) is not always x * x; sin and cos are not merged into sincos).
"""

import sys

from setuptools import Extension, setup

if sys.platform == "win32":  # pragma: no cover - MSVC: strict floating point
    FLAGS = ["/O2", "/fp:strict"]
else:
    FLAGS = [
        "-O2",
        "-ffp-contract=off",
        "-fno-fast-math",
        "-fno-builtin-pow",
        "-fno-builtin-exp",
        "-fno-builtin-sin",
        "-fno-builtin-cos",
        "-fno-builtin-atan2",
        "-fno-builtin-acos",
    ]

setup(
    ext_modules=[
        Extension(
            "kobot_simkernel",
            sources=[
                "src/module.c",
                "src/config.c",
                "src/sync.c",
                "src/world.c",
                "src/senses.c",
                "src/pymath.c",
            ],
            depends=["src/kernel.h"],
            extra_compile_args=FLAGS,
        )
    ]
)
