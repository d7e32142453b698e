site_name: ace-plug
site_description: ACE (ICML 2024) as plug-ins for any reinforcement-learning code base
strict: true
docs_dir: docs
exclude_docs: |
  *.py
extra_css:
  - stylesheets/extra.css
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_sphinx_roles.py:SphinxRoles
            docstring_style: google
            filters: public
            show_root_toc_entry: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            merge_init_into_class: true
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
nav:
  - Home: index.md
  - ACE in your loop: ace-in-your-loop.md
  - Adding an agent: adding-an-agent.md
  - Reference agents:
      - integrations/index.md
      - SAC, ACE and ablations: integrations/sac.md
      - TD3: integrations/td3.md
      - REDQ: integrations/redq.md
      - BAC: integrations/bac.md
      - CQL (offline): integrations/cql.md
      - DrM: integrations/drm.md
      - stable-baselines3: integrations/sb3.md
      - TorchRL: integrations/torchrl.md
  - Environments: suites.md
  - Reproducing the paper:
      - Presets and the study command: reproducing.md
      - Paper vs code: paper-vs-code.md
      - "Evidence: 2 tasks, 10 seeds, 100,000 steps": evidence/long.md
      - "Evidence: HalfCheetah, 24 seeds, 200,000 steps": evidence/200k.md
      - "Evidence: sparse rewards": evidence/sparse.md
      - "Pilot: choosing a Meta-World task": evidence/pilot.md
      - "Earlier: HalfCheetah, 15,000 steps (logs lost)": evidence/halfcheetah.md
      - "Earlier: 3-seed studies of each agent": evidence/earlier.md
  - Guarantees: guarantees.md
  - Benchmarks:
      - benchmarks/index.md
      - "Update speed: SAC, TD3, BAC, REDQ": benchmarks/updates.md
      - "Populations: many seeds in one process": benchmarks/populations.md
      - Critic ensembles and Ray: benchmarks/scaling.md
      - "Causal weights: estimators": benchmarks/causal.md
      - "Causal weights: costs": benchmarks/causal-costs.md
      - stable-baselines3 wrappers: benchmarks/sb3.md
      - "Earlier: SAC vs stable-baselines3 on older code": benchmarks/throughput.md
  - API reference:
      - ace_plug: api/ace_plug.md
      - integrations.common and study: api/integrations-common.md
