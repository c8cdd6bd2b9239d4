site_name: ssfx
site_description: Differentiable screen-space effects in JAX, with Mitsuba 3 G-buffers and references
docs_dir: docs
site_dir: site
strict: true

# Keep the figure script out of the built site (it is a source, not a page).
exclude_docs: |
  figures/*.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Conventions: conventions.md
  - G-buffer EXR format: gbuffer_format.md
  - Data generation: data_generation.md
  - Ambient occlusion: ao.md
  - AO error study: ao_error_study.md
  - Screen-space reflections: ssr.md
  - Antialiasing: aa.md
  - Depth of field: dof.md
  - Fitting: fitting.md
  - Reference tests: reference_tests.md
  - Dependencies: dependencies.md
  - Benchmarks: benchmarks.md
