site_name: agiletrack
site_description: >-
  High-speed trajectory tracking for the Crazyflie 2.1: batched simulator, firmware attitude
  stack, B-spline trajectories, trackers and the thesis's Monte Carlo comparison.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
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
  - Command line and library: usage.md
  - Architecture: architecture.md
  - Model and decisions: model.md
  - Firmware presets: firmware.md
  - Vehicles: vehicles.md
  - Trackers: trackers.md
  - Results: results.md
  - Robustness: robustness.md
  - Ray cluster: cluster.md
  - "Cross-entropy tracker (cem)": cem.md
  - "PPO tracker (ppo)": ppo.md
  - Swarm and avoidance: swarm-avoid.md
  - Hardware and sitl: hardware.md
  - Performance: performance.md
  - Testing: testing.md
  - Specification: spec.md
  - Changelog: changelog.md
