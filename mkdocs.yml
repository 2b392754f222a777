# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`, as
# tests/test_docs.py does). Pages are in docs/; docs/hooks.py renders the parts read from the code.
site_name: formation-jax
site_description: Differentiable 6DOF leader-follower spacecraft formation simulation in JAX
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Scenario reference: scenario.md
  - Commands: commands.md
  - Monte Carlo: monte-carlo.md
  - Tuning and control: tuning.md
  - Flight software: flight-software.md
  - Gradients and adjoints: gradients.md
  - Validation: validation.md
  - The seeds' corrections: seeds.md
  - Linear models: linear.md
  - Benchmarks: benchmarks.md
  - API reference: api.md

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      # benchmarks/README.md is included whole by docs/benchmarks.md: the measured tables exist once
      base_path: [!relative $config_dir]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # the types are in the signatures, not repeated in the docstrings
              warn_missing_types: false
              # "Args: samples, seed: ..." documents two parameters in one entry
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 3

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
