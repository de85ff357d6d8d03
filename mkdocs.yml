# the docs site: pip install -e ".[docs]" && mkdocs serve   (CI: mkdocs build --strict)
site_name: oneact-gym
site_description: Teach a robot arm a manipulation task from one demonstration (One ACT Play).
docs_dir: docs
# the figures' scripts stay in the repository, not on the site
exclude_docs: |
  scripts/
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.highlight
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
      handlers:
        python:
          options:
            # wrappers/ mounted as oneact_gym.wrappers (package-dir), Sphinx roles as code
            extensions: [docs/scripts/griffe_oneact.py]
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started:
      - Quickstart: quickstart.md
      - Your own task env: custom_env.md
      - Recording a demo: recording.md
  - Concepts:
      - The demo file and the warp: demo_format.md
      - Augmentation: augmentation.md
      - ACT: act.md
      - Executing chunks: ensembling.md
      - LeRobot and robomimic: lerobot.md
      - Hardware (Franka): hardware.md
      - Scale (Ray, torchrun): scale.md
      - Architecture: architecture.md
  - Results: results.md
  - API reference:
      - Overview: api/index.md
      - Tasks and envs: api/envs.md
      - Demonstrations: api/demo.md
      - Augmentation: api/augment.md
      - Datasets: api/data.md
      - Policies: api/policies.md
      - Execution modes: api/execution.md
      - Wrappers: api/wrappers.md
      - Evaluation: api/evaluation.md
      - Experiments: api/experiments.md
