"""Sphinx configuration of the documentation site: the pages of docs/ (Markdown, MyST) and an API
reference from the docstrings (autodoc).  Build it, warnings as errors, with::

    pip install -e ".[docs]"
    sphinx-build -W --keep-going -b html docs docs/_build/html
"""

import imagery

project = "imagery"
author = "The imagery developers"
copyright = "The imagery developers, MIT license"
release = version = imagery.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.viewcode"]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# ablation.md is the table `imagery ablation` writes: ablation-study.md includes it.
exclude_patterns = ["_build", "ablation.md", "*.csv", "*.json", "*.toml"]

myst_heading_anchors = 3  # links to a page's sections, as GitHub renders them (page.md#section)
myst_enable_extensions = ["colon_fence"]

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_class_signature = "separated"
autodoc_inherit_docstrings = False  # not Gymnasium's text under RakeToyEnv.step

html_theme = "furo"
html_title = f"imagery {release}"
html_static_path: list[str] = []
