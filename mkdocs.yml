# The docs site: `mkdocs build --strict` (CI) or `mkdocs serve`; pages in docs/.
# At the top level because MkDocs refuses a docs_dir that holds its own config file, and the
# pages keep the docs/... paths the code and the tests cite.
site_name: drillbench
site_description: Hardware-in-the-loop test bench for drillstring stick-slip controllers on CAN
docs_dir: docs
site_dir: build/site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

# Every link, anchor and page is checked: a broken one fails the strict build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.details

hooks:
  - scripts/mkdocs_hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            heading_level: 2

not_in_nav: |
  /figures/compare/metrics.md
  /figures/compare-drive/metrics.md
  /figures/population/success.md
  /figures/population-seed2/success.md

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - How-to:
      - Your own well: howto/well.md
      - Your own controller: howto/controller.md
      - Exchanging logs (CAN logs, Foxglove): howto/log-exchange.md
      - An external ECU: howto/external-ecu.md
      - A real CAN adapter: howto/real-adapter.md
      - A campaign in CI: howto/campaign-ci.md
  - Reference:
      - Command line: reference/cli.md
      - Scenario keys: reference/scenario.md
      - Controller parameters: reference/controllers.md
      - Campaign keys: reference/campaign.md
      - CAN frames: reference/can.md
      - Log topics: reference/recording.md
      - Run metrics: reference/metrics.md
      - "API: the controller contract": api/controllers.md
      - "API: the scenario": api/config.md
      - "API: the loop": api/loop.md
  - Background:
      - The plant model: background/model.md
      - "The plant against Aarsnes & Shor": plant/aarsnes-shor.md
      - The odd/even cell coupling: plant/cell-coupling.md
      - "The top drive's torque path": plant/drive-dynamics.md
      - The control-law contract: background/controllers.md
      - The control laws: background/laws.md
      - The observer and the predictors: background/observer.md
      - "Results: every law on every scenario": background/results.md
      - "Scenario C: absorbing the release's waves": background/scenario-c.md
      - "Wells nobody tuned for: the population": background/population.md
      - The CAN layer: background/can.md
      - "Bus integrity: what a shared bus can do to a run": bus/integrity.md
      - HIL runs: background/hil.md
      - Recording: background/recording.md
      - Campaigns: background/campaigns.md
      - "After a run: replay, review, export, report": background/after-a-run.md
      - Benchmarks: background/benchmarks.md
      - "Performance: where a step's time goes": performance.md
      - Departures from the paper: background/departures.md
  - Development:
      - Architecture: architecture.md
      - SocketCAN tests in a VM: development/vcan-vm.md
      - The tests on a slow or busy machine: development/testing.md
      - These docs: development/docs.md
