"""mkdocs hook: the scenario reference page, generated from the schema at every build."""

from __future__ import annotations

from mkdocs.structure.files import File, Files

from rlfj.scenario.reference import render

PAGE = "reference/scenario.md"


def on_files(files: Files, config, **kwargs) -> Files:  # noqa: ANN001 - mkdocs' hook signature
    if files.get_file_from_path(PAGE) is None:
        files.append(File.generated(config, PAGE, content=render()))
    return files
