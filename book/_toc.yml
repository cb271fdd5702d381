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
  - caption: Back matter
    chapters:
      - file: bibliography
