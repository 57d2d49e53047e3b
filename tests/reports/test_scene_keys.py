"""The scene-key reference (docs/scene_keys.md) is generated from the dataclasses and kept in sync."""
from pathlib import Path

from fem.reports import scene_keys

DOC = Path(__file__).resolve().parents[2] / "docs" / "scene_keys.md"


def test_the_reference_page_is_the_generated_one():
    assert DOC.read_text() == scene_keys.markdown(), "run `fem keys --write docs/scene_keys.md`"


def test_every_key_of_both_dimensions_has_a_meaning():
    import dataclasses

    for rows in scene_keys.sections().values():
        for section, cls, _ in rows:
            notes = scene_keys.field_comments(cls)
            missing = [f.name for f in dataclasses.fields(cls) if not notes.get(f.name)]
            assert missing == [], (section, missing)


def test_a_field_comment_continues_on_comment_lines():
    from fem.open_cell.scene import OutputSpec

    assert scene_keys.field_comments(OutputSpec)["times"].endswith("(of the saturated exchange with the same "
                                                                   "velocity law and v_uh)")
