from pathlib import Path

from uvsopt.scenario_keys import KEY_DOCS, scenarios_markdown, schema_keys

DOC = Path(__file__).resolve().parent.parent / "docs" / "scenarios.md"


def test_every_schema_key_is_documented():
    missing = [k for k in schema_keys() if k not in KEY_DOCS]
    assert not missing, f"describe these keys in uvsopt/scenario_keys.py: {missing}"


def test_docs_scenarios_md_is_generated_from_the_schema():
    assert DOC.read_text() == scenarios_markdown(), (
        "docs/scenarios.md is stale: regenerate it with "
        "python -c 'from uvsopt.scenario_keys import scenarios_markdown as m; "
        "open(\"docs/scenarios.md\", \"w\").write(m())'"
    )
