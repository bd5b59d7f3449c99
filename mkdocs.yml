site_name: curio
site_description: Curiosity-driven learning of pushing affordances, TorchRL-native
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo
nav:
  - Home: index.md
  - Guide: guide.md
  - Results: results.md
  - Scenarios and interest models: curiosity_scenarios.md
  - Polyflaps of any shape: objects.md
  - Design and deviations: design.md
  - Notes:
      - The world model as a module: world_model.md
      - Scaling out: scaling.md
      - Files and inputs you can trust: files.md
      - The physics step: physics_step.md
      - Figures: figures.md
  - API reference:
      - curio.envs: api/envs.md
      - curio.world_models: api/world_models.md
      - curio.intrinsic: api/intrinsic.md
      - curio.planning: api/planning.md
      - curio.experiments: api/experiments.md
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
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
              warn_unknown_params: false
              warn_missing_types: false
              returns_named_value: false
              returns_multiple_items: false
            show_root_heading: true
            show_source: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
