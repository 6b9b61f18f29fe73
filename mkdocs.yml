site_name: baornn_torch
site_description: BAORNN (Khan, Li & Cao 2021) in PyTorch, for tracking under remote-center-of-motion constraints
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  generated/*.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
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
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            members_order: source
            show_signature_annotations: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - The paper and the cell: paper.md
  - BAORNN+: plus.md
  - Controllers and peers: controllers.md
  - The physics plant: plant.md
  - On a robot's bus (ROS 2): ros.md
  - Gradients through the controller: grad.md
  - Planning: planning.md
  - The viewer: viewer.md
  - Clinical scenarios: scenarios.md
  - The command line: cli.md
  - The benchmark: benchmark.md
  - Where we depart from the paper: departures.md
  - Extending it: extending.md
  - Contributing: contributing.md
  - Benchmark files: archive.md
  - API:
      - The cell and its layers: api/cell.md
      - BAORNN+ and presets: api/plus.md
      - Controllers and peers: api/controllers.md
      - The unrolled network and the loop: api/rollout.md
      - Gradients: api/grad.md
      - The physics plant: api/plant.md
      - The ROS 2 node: api/ros.md
      - Planning: api/planning.md
      - Scene, paths and zones: api/scene.md
      - The app, records and logging: api/app.md
      - The viewer: api/viewer.md
      - The benchmark: api/bench.md
