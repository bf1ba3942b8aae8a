site_name: encircle
site_description: Quadrotor swarms that detect, locate, encircle and track moving ground vehicles without colliding.
docs_dir: docs
site_dir: build/site
strict: true
exclude_docs: |
  /_ext/

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Command line: cli.md
  - Scenario files: scenarios.md
  - Method and deviations: design.md
  - Perception: perception.md
  - Swarm over MQTT: swarm.md
  - Ground station in the browser: web.md
  - Flight controllers (MAVLink, SITL): flight.md
  - Performance:
      - performance.md
      - Bench table: bench/bench.md
      - Peer table: bench/peers.md
      - Runner table: bench/runner.md
  - Results: results.md
  - API reference:
      - api/index.md
      - Scenario: api/scenario.md
      - Simulation: api/simulation.md
      - Control law: api/control.md
      - Interfaces: api/interfaces.md
