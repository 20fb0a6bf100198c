# The documentation site: the guides in docs/ and an API reference built from the docstrings
# (mkdocstrings). Build: pip install -e ".[docs]" && mkdocs build --strict (CI does).
site_name: cartpole-twin
site_description: Digital twin of the Bialystok inverted pendulum on a motor-driven cart
docs_dir: docs
site_dir: site
strict: true
nav:
  - Home: index.md
  - The rig: rig.md
  - Swing-up: swingup.md
  - Tuning the stiction compensation: tuning.md
  - The MCU's balance law: mcu_law.md
  - API reference:
      - controller: api/controller.md
      - twin: api/twin.md
      - hardware: api/hardware.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            members_order: source
            filters: ["!^_"]
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
