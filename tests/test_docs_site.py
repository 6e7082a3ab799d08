"""The documentation site's structure, checked without mkdocs (cheap; `mkdocs build --strict` in CI does the rest).

- every page file under site-docs/ is in the nav of mkdocs.yml, and every nav entry exists (the notebooks come
  from notebooks/, added at build time by site-docs/_hooks.py);
- every public name of rattlejax has a ``::: rattlejax.name`` entry on an API reference page, and every entry
  names a public name;
- every relative link and image on the pages resolves (the hook's virtual paths mapped to the repository).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MKDOCS = ROOT / "mkdocs.yml"
DOCS = ROOT / "site-docs"
# the hook's virtual folders in the site -> the repository folders they come from (site-docs/_hooks.py)
VIRTUAL = {"figures": ROOT / "docs", "benchmarks/results": ROOT / "benchmarks" / "results",
           "notebooks": ROOT / "notebooks"}
PAGE = re.compile(r"([\w./-]+\.(?:md|ipynb))\s*$")

pytestmark = pytest.mark.skipif(not MKDOCS.exists(), reason="no mkdocs.yml")


def _nav_block(text: str) -> list[str]:
    lines = text.splitlines()
    start = lines.index("nav:")
    block = []
    for line in lines[start + 1:]:
        if line and not line[0].isspace() and not line.startswith("#"):
            break  # the next top-level key
        block.append(line)
    return block


def nav_pages() -> list[str]:
    """The page paths of the nav, relative to site-docs/ (a regex: no YAML parser needed)."""
    pages = []
    for line in _nav_block(MKDOCS.read_text()):
        code = line.split(" #")[0].rstrip()
        m = PAGE.search(code)
        if m and code.lstrip().startswith("-"):
            pages.append(m.group(1))
    return pages


def _yaml_pages(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, list):
        return [p for item in node for p in _yaml_pages(item)]
    if isinstance(node, dict):
        return [p for value in node.values() for p in _yaml_pages(value)]
    return []


def page_files() -> set[str]:
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    pages |= {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    return pages


def source_of(page: str) -> Path:
    """The file a site path comes from (site-docs/, or a repository folder the hook adds)."""
    for virtual, folder in VIRTUAL.items():
        if page.startswith(virtual + "/"):
            return folder / page[len(virtual) + 1:]
    return DOCS / page


def test_nav_parser_agrees_with_yaml():
    yaml = pytest.importorskip("yaml")
    # mkdocs.yml may carry tags for mkdocs' own loader; the nav is plain YAML either way
    config = yaml.load(MKDOCS.read_text(), Loader=type("L", (yaml.SafeLoader,), {}))
    assert _yaml_pages(config["nav"]) == nav_pages()


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    nav = nav_pages()
    assert len(nav) == len(set(nav)), f"pages listed twice in the nav: {sorted({p for p in nav if nav.count(p) > 1})}"
    missing = sorted(p for p in nav if not source_of(p).is_file())
    assert not missing, f"nav entries of mkdocs.yml without a file: {missing}"
    omitted = sorted(page_files() - set(nav))
    assert not omitted, f"page files not in the nav of mkdocs.yml (add them under nav:): {omitted}"


def _public_names() -> set[str]:
    init = (ROOT / "src" / "rattlejax" / "__init__.py").read_text()
    return set(re.findall(r"\bas ([A-Za-z]\w*)\b", init))


def test_every_public_name_has_an_api_entry():
    entries: dict[str, str] = {}
    for page in sorted((DOCS / "api").glob("*.md")):
        for name in re.findall(r"^::: rattlejax\.(\w+)\s*$", page.read_text(), flags=re.M):
            assert name not in entries, f"rattlejax.{name} is documented twice ({entries[name]}, {page.name})"
            entries[name] = page.name
    public = _public_names()
    assert len(public) > 50
    missing = sorted(public - set(entries))
    assert not missing, (f"public names without an API reference entry (add '::: rattlejax.NAME' to the page of "
                         f"their layer in site-docs/api/): {missing}")
    unknown = sorted(set(entries) - public)
    assert not unknown, f"API reference entries that are not public names of rattlejax: {unknown}"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _links(page: str, text: str):
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    text = re.sub(r"`[^`\n]*`", "", text)
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # external, or an anchor on the page itself (mkdocs checks anchors)
        path = target.split("#")[0]
        yield target, (Path(page).parent / path).as_posix()


def _normalise(path: str) -> str:
    parts: list[str] = []
    for part in path.split("/"):
        if part == "..":
            if not parts:
                return "../" + path  # outside the site: broken
            parts.pop()
        elif part not in ("", "."):
            parts.append(part)
    return "/".join(parts)


def test_every_relative_link_resolves():
    broken = []
    for md in sorted(DOCS.rglob("*.md")):
        page = md.relative_to(DOCS).as_posix()
        text = md.read_text()
        # pages that include another file (pymdownx.snippets) link from where they are included
        for include in re.findall(r'^--8<-- "([^"]+)"\s*$', text, flags=re.M):
            text += "\n" + (ROOT / include).read_text()
        for target, path in _links(page, text):
            resolved = _normalise(path)
            if resolved.startswith("../") or not source_of(resolved).exists():
                broken.append(f"{page}: {target}")
    assert not broken, f"links that do not resolve in the site: {broken}"
