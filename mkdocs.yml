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
      - "Evidence: ACE vs CausalSAC vs SAC, the powered study": evidence/long.md
      - "Evidence: HalfCheetah, 10 seeds": evidence/halfcheetah.md
      - "Evidence: pilot": evidence/pilot.md
      - "Evidence: sparse rewards": evidence/sparse.md
      - "Evidence: earlier studies": evidence/earlier.md
  - Guarantees: guarantees.md
  - Benchmarks:
      - benchmarks/index.md
      - Causal weights: benchmarks/causal.md
      - Causal weights, costs: benchmarks/causal-costs.md
      - Throughput, first measurement: benchmarks/throughput.md
      - Throughput, no host sync: benchmarks/throughput-updates.md
      - Throughput, fused update (current): benchmarks/throughput-fused.md
      - Throughput, 64x2: benchmarks/throughput-small.md
      - stable-baselines3: benchmarks/sb3.md
      - Ensembles, populations, Ray: benchmarks/scaling.md
  - API reference:
      - ace_plug: api/ace_plug.md
      - integrations.common and study: api/integrations-common.md
