site_name: pilotsim
site_description: Design forcing functions, simulate and identify human manual-control (pilot) models
repo_url: https://example.invalid/pilotsim
edit_uri: ""
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            extensions: [tools/docs_roles.py]  # Sphinx roles (:class:`X`) as links
nav:
  - Home: index.md
  - Tutorial (Python): tutorial.md
  - Vocabulary: vocabulary.md
  - Guide:
      - Identification: identification.md
      - Frequency responses: frequency.md
      - Diagnosis: diagnose.md
      - Experiment design: design.md
      - Time-varying pilots: time-varying.md
      - Plugins: plugins.md
      - Sweeps at scale: scaling.md
      - The paper's study: reproduction.md
      - Multi-subject studies: study.md
      - Running an experiment: experiment.md
      - CPHS2017 protocol: cphs2017-protocol.md
  - CLI reference: cli.md
  - API reference:
      - The notebook API: api/index.md
      - Records: api/records.md
      - Models and effects: api/models.md
      - Simulation: api/simulate.md
      - Identification: api/identify.md
      - Experiment design: api/design.md
      - Frequency responses: api/frf.md
      - Sweeps: api/sweep.md
      - Diagnosis: api/diagnose.md
      - Studies: api/study.md
      - Tracking: api/track.md
      - Plugin interfaces: api/hookspecs.md
      - Plots: api/plot.md
  - Changelog: changelog.md
