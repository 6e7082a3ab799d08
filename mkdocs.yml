# The rattlejax documentation site. Build: pip install -e ".[docs]" && mkdocs build --strict
site_name: rattlejax
site_description: Gear-rattle simulation of automotive drivelines in JAX and diffrax
docs_dir: site-docs
site_dir: build/site          # build/ is git-ignored
strict: true
# the hook adds docs/*.png, benchmarks/results/*.png and notebooks/*.ipynb to the build (nothing copied into git)
hooks:
  - site-docs/_hooks.py
exclude_docs: |
  _hooks.py
  __pycache__/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:          # benchmarks/index.md includes benchmarks/README.md (one source for the tables)
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocs-jupyter:
      execute: false            # the committed notebooks are executed (notebooks/build.py); render them as they are
      include: ["notebooks/*.ipynb"]
      include_source: true
      cache_dir: build/mkdocs-jupyter-cache   # git-ignored
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # the docstrings give types and shapes in prose ("shape (n_state,)"), not in the Args: lines, and
              # document related arguments together ("t0, t1: ..."); render those as written
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - "Gear and NVH engineers: does it rattle?": tutorials/nvh-engineer.md
      - "Dynamics researchers: orbits, exponents, basins": tutorials/dynamics-researcher.md
  - How-to:
      - Study files and every key: how-to/study-files.md
      - Ensembles and stores: how-to/ensembles.md
      - Several devices and hosts: how-to/devices.md
      - Choosing an engine and a solver: how-to/solvers.md
      - Reproducing the paper: how-to/reproduce.md
      - Load sharing of pitch errors: how-to/pitch-load-sharing.md
  - Notebooks:
      - The paper, reproduced: notebooks/01_paper_reproduced.ipynb
      - Monte Carlo over an ISO 1328 class: notebooks/02_montecarlo_iso.ipynb
      - Clutch sensitivity and design: notebooks/03_clutch_sensitivity.ipynb
      - Performance: notebooks/04_performance.ipynb
      - The zeta = 1e-2 story: notebooks/05_zeta_1e-2_story.ipynb
  - The paper and our reading: paper.md
  - Benchmarks: benchmarks/index.md
  - API reference:
      - api/index.md
      - Kernels: api/kernels.md
      - Models: api/models.md
      - Solving: api/solving.md
      - Analysis: api/analysis.md
      - Ensembles and Monte Carlo: api/ensembles.md
      - Sensitivity and design: api/sensitivity.md
      - Dynamics: api/dynamics.md
  - Development: development.md
