site_name: stlmarl
site_description: STL-guided multi-agent RL on Ray, tracked in MLflow
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - STL:
      - The STL language: stl-language.md
      - The spec file reference: spec-reference.md
  - Tutorials:
      - Write your own spec: tutorials/write-your-own-spec.md
      - Add your own scenario: tutorials/add-your-own-scenario.md
  - Scenarios:
      - Traffic-jam: scenarios/traffic-jam.md
      - MPE: scenarios/mpe.md
  - The safety shield: shield.md
  - Methods and algorithms: methods.md
  - Training: training.md
  - Sweeps, reports and reproduction: sweeps.md
  - Results: results.md
  - Why the STL reward learns slower: ablations.md
  - The platform and a cluster: platform.md
  - Development: development.md
  - History:
      - MPE training history: mpe_training_history.md
  - API:
      - STL: api/stl.md
      - Shield: api/shield.md
      - Scenarios: api/scenarios.md
      - Jobs: api/jobs.md
