# Jupyter Book 1.x configuration (Sphinx based; builds fully offline, see INSTALL.md).
title: "Extended Koopman Models, rebuilt"
author: ekm_lite contributors
copyright: "2026"
only_build_toc_files: true

execute:
  # Each chapter runs once and is cached in book/_build/.jupyter_cache; a chapter whose code is
  # unchanged is not executed again. CI builds from the chapters its nbmake run executed.
  execute_notebooks: cache
  timeout: 600  # seconds one cell may run: a stalled kernel fails the build with a message
  allow_errors: false
  stderr_output: remove-warn

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist

bibtex_bibfiles:
  - references.bib

html:
  use_repository_button: false
  use_issues_button: false
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: ""
  thebe: false

sphinx:
  local_extensions:
    bib_labels: _ext  # author-year labels in the bibliography
  config:
    # Jupyter Book's default extensions without sphinx_thebe: the book has no live-code
    # buttons, and thebe put an unused CDN URL (declared twice: a console error) on every page.
    extensions: [sphinx_togglebutton, sphinx_copybutton, myst_nb, jupyter_book, sphinx_comments,
                 sphinx_external_toc, sphinx.ext.intersphinx, sphinx_design, sphinx_book_theme,
                 sphinxcontrib.bibtex,
                 bib_labels,  # book/_ext (local_extensions above): author-year labels
                 # the API reference (api.md), from the docstrings (Google style: napoleon)
                 sphinx.ext.autodoc, sphinx.ext.autosummary, sphinx.ext.napoleon]
    # Everything the pages load comes from the book itself: scripts/setup.sh puts these npm
    # packages into book/_vendor, served as a static path. (Not under _static: Jupyter Book
    # would add a <script> tag for every .js file it finds there. Keep book/ free of a
    # _static folder, or it globs this path too.)
    # _assets: the book's own script for the widget manager (widgets-setup.js says why).
    html_static_path: [_vendor, _assets]
    mathjax_path: mathjax/tex-chtml.js
    nb_ipywidgets_js:
      require.js: {}
      widgets-setup.js: {}
      html-manager/embed-amd.js: {}
    bibtex_reference_style: author_year
    bibtex_default_style: author_year  # labels "Amos et al. 2017" (book/_ext/bib_labels.py)
    nb_render_markdown_format: gfm  # tables in Markdown outputs (horizon tables)
    html_show_copyright: false
    # pydata-sphinx-theme's template variable for the light/dark mode: unset, a first visit
    # (nothing in localStorage) logged the console error "Got invalid theme mode".
    html_context:
      default_mode: auto
    # The API reference (api.md) is one page: autosummary tables without :toctree:, each
    # followed by automodule. No stub pages are generated: _toc.yml lists every page, and
    # only_build_toc_files would leave generated ones out of the build anyway.
    autosummary_generate: false
    autodoc_member_order: bysource  # the order of __all__, or of the source
    napoleon_numpy_docstring: false  # the docstrings are Google style
    # The book builds offline, without intersphinx inventories: types from outside ekm_lite
    # in signatures stay unlinked. Everything of ekm_lite's own must resolve (-n).
    nitpick_ignore_regex:
      - [py:class, "(numpy|np|torch|pathlib|collections\\.abc|matplotlib|ipywidgets)\\..*"]
      # private types in public signatures stay unlinked (the API page documents the public ones)
      - [py:class, "ekm_lite(\\.\\w+)*\\._\\w+(\\.\\w+)*"]
