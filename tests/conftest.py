import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

if os.environ.get("RATTLEJAX_TYPECHECK", "0") == "1":
    # run-time checks of the jaxtyping annotations (shapes and dtypes) of every rattlejax function and
    # dataclass, as diffrax runs its tests: the hook must be installed before rattlejax is first imported
    from jaxtyping import install_import_hook

    install_import_hook("rattlejax", "beartype.beartype")

import rattlejax  # noqa: E402,F401  (switches float64 on before any test builds arrays)

# compiled programs kept on disk and shared by the workers and by .ci/run's later stages (RATTLEJAX_COMPILATION_CACHE
# names the folder; "off" keeps it off): most of the suite's time is compiling
rattlejax.enable_compilation_cache()
