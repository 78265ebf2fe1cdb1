"""docs/scenes.md is the scene schema rendered by `pdjax.scene.schema_markdown`: regenerate it when the
schema changes (the command is in its header)."""

from pathlib import Path

from pdjax.scene import SCHEMA, SCHEMA_DOC_COMMAND, SECTIONS_LIST, TOP, schema_markdown

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenes.md"


def test_docs_scenes_md_is_the_generated_schema():
    assert DOC.read_text() == schema_markdown(), f"docs/scenes.md is out of date: run {SCHEMA_DOC_COMMAND}"


def test_every_table_and_field_is_rendered():
    md = schema_markdown()
    assert SCHEMA_DOC_COMMAND in md.splitlines()[2]
    for name, fields in [("", TOP)] + list(SCHEMA.items()):
        if name:
            assert f"\n## {f'[[{name}]]' if name in SECTIONS_LIST else f'[{name}]'}\n" in md, name
        for key in fields:
            assert f"| `{key}` |" in md, (name, key)
    assert '| `dtype` | one of `"float64"`, `"float32"` | `"float64"` | floating-point precision |' in md
    assert "| `density` | number > 0 | **required** |" in md
