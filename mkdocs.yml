site_name: formation_mj
site_description: A MuJoCo testbed for formation control of differential-drive robots
docs_dir: docs
site_dir: site
# pages as page.html, so the site also works opened from the disk (file://) and media paths are
# plain relative names
use_directory_urls: false
strict: true
exclude_docs: |
  gen/
  generated/_snippets/
  *.json

theme:
  name: material
  # no web fonts: the site loads nothing from outside (the browser test checks every request)
  font: false
  features:
    - navigation.sections
    - navigation.top
    - search.suggest
    - content.code.copy
  palette:
    scheme: default
    primary: indigo

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Examples: examples.md
  - Environments:
      - Overview: guide/environments.md
      - Cards: generated/envs/index.md
      - transport_v0: generated/envs/transport_v0.md
      - follow_v0 (l–ψ): generated/envs/follow_v0.md
      - follow_v0 (l–l): generated/envs/follow_v0_ll.md
      - follow_v0 (d, φ): generated/envs/follow_v0_dphi.md
      - follow_v0 (offset): generated/envs/follow_v0_offset.md
      - follow_v0 (camera): generated/envs/follow_v0_camera.md
      - Tracking-v0: generated/envs/tracking_v0.md
  - Papers:
      - generated/papers/index.md
      - Seed 000: generated/papers/s000.md
      - Seed 001: generated/papers/s001.md
      - Seed 002: generated/papers/s002.md
      - Seed 003: generated/papers/s003.md
      - Seed 004: generated/papers/s004.md
  - Robots:
      - generated/robots/index.md
      - burger: generated/robots/burger.md
      - waffle_pi: generated/robots/waffle_pi.md
      - s000_small: generated/robots/s000_small.md
      - mtracker: generated/robots/mtracker.md
  - Guides:
      - Runs and outputs: guide/runs.md
      - Scenario files: scenarios.md
      - Training: guide/training.md
      - Comparing controllers: guide/comparing.md
      - Physics settings: physics.md
  - Results:
      - Comparison: results/compare.md
      - Gap table: results/gap.md
      - Speed: results/speed.md
  - Reference:
      - CLI: generated/cli.md
      - API:
          - api/index.md
          - Environments: api/envs.md
          - Policies and training: api/rl.md
          - Control: api/control.md
          - Physics: api/physics.md
          - Scenario runs: api/pipeline.md
          - Studies: api/studies.md
          - Media and processes: api/media.md
          - Resources: api/resources.md
      - Code layout: layout.md
  - Scaling: scaling.md
  - Rendering: rendering.md
  - Extending: extending.md
  - Tasks: tasks.md
  - Contributing: contributing.md
  - Changelog: changelog.md
