format: jb-book
root: intro
parts:
  - caption: The foundation
    chapters:
      - file: 01_koopman_and_the_double_well
  - caption: Back matter
    chapters:
      - file: bibliography
