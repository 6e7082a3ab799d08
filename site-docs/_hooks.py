"""mkdocs hook: add the repository's figures and executed notebooks to the site at build time.

The figures live in ``docs/`` and ``benchmarks/results/`` (the README and the pages link them there) and the executed
notebooks in ``notebooks/``. Nothing is copied into ``site-docs/`` or committed twice: ``on_files`` adds each file
to mkdocs' file collection under a virtual path, so pages link them relatively and ``mkdocs build --strict``
checks those links like any other.

| repository path | path in the site |
| --- | --- |
| ``docs/*.png`` | ``figures/*.png`` |
| ``benchmarks/results/*.png`` | ``benchmarks/results/*.png`` (where ``benchmarks/README.md``, included, links them) |
| ``notebooks/*.ipynb`` | ``notebooks/*.ipynb`` (rendered by mkdocs-jupyter) |
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent

EXTERNAL = (
    ("docs", "*.png", "figures"),
    ("benchmarks/results", "*.png", "benchmarks/results"),
    ("notebooks", "*.ipynb", "notebooks"),
)


# before the plugins (mkdocs-jupyter converts the .ipynb files it finds in its own on_files)
@event_priority(100)
def on_files(files: Files, config) -> Files:
    for folder, pattern, target in EXTERNAL:
        for path in sorted((ROOT / folder).glob(pattern)):
            uri = f"{target}/{path.name}"
            if files.get_file_from_path(uri) is not None:
                continue
            if target == folder and target == "notebooks":
                # a real File rooted at the repository (mkdocs-jupyter's wrapper reads abs_src_path from src_dir)
                files.append(File(uri, src_dir=str(ROOT), dest_dir=config.site_dir,
                                  use_directory_urls=config.use_directory_urls))
            else:
                files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files


# The docstrings use Sphinx roles (":func:`solve`", ":class:`rattlejax.PitchSampler`"), which Markdown renders as
# the literal role followed by code. Drop the role and link the name to its API entry when it is public
# (mkdocs-autorefs resolves the marker; "optional": no warning for names without an entry, e.g. private modules).
_ROLE = re.compile(r":(?:func|class|meth|attr|mod|data|obj|exc):\s*<code>(?:~)?([\w.]+)</code>")


def _link(match: re.Match) -> str:
    name = match.group(1)
    code = f"<code>{name}</code>"
    if name.startswith("rattlejax._") or name.split(".")[0] in ("jax", "diffrax", "numpy", "np", "jnp", "eqx"):
        return code
    identifier = name if name.startswith("rattlejax.") else f"rattlejax.{name}"
    return f'<autoref identifier="{identifier}" optional>{code}</autoref>'


@event_priority(100)
def on_page_content(html: str, page, config, files) -> str:
    return _ROLE.sub(_link, html)
