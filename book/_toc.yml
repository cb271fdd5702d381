format: jb-book
root: intro
parts:
  - caption: The foundation
    chapters:
      - file: 01_koopman_and_the_double_well
  - caption: Three model classes
    chapters:
      - file: 02_deep_koopman
      - file: 03_convex_koopman
      - file: 04_extended_koopman
      - file: 05_double_well_results
  - caption: The quadruped
    chapters:
      - file: 06_quadruped
  - caption: Control
    chapters:
      - file: 07_mpc
      - file: 08_quadruped_control
  - caption: Back matter
    chapters:
      - file: shipped_models
      - file: api
      - file: notation
      - file: bibliography
