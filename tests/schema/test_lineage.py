"""A preset's lineage (server/schema/lineage.py): the shipped preset it descends from, kept through every step."""

from __future__ import annotations

import pytest

from server.schema import load_preset, preset_from_dict
from server.schema.lineage import Lineage, changed_against, derived_description, lineage_of


def variant(name: str, description: str = "", **settings: float):
    """fr3_paper_h1 renamed, described, with ``section.field=value`` settings (``trigger__alpha=0.1``)."""
    data = load_preset("fr3_paper_h1").model_dump(mode="json")
    data.update(name=name, description=description)
    for key, v in settings.items():
        section, field = key.split("__")
        data[section][field] = v
    return preset_from_dict(data)


def test_a_shipped_preset_is_its_own_lineage_edited_or_not():
    assert lineage_of(load_preset("fr3_paper_h1")) == Lineage("fr3_paper_h1")
    assert lineage_of(variant("fr3_paper_h1", trigger__alpha=0.2)) == Lineage("fr3_paper_h1")


@pytest.mark.parametrize(
    ("name", "description", "expected"),
    [
        ("fr3_paper_h1_t226", "Paper case B", ("fr3_paper_h1", ("study point #226",))),
        # today's export of a study point: the parent named was the study point, not the shipped preset
        (
            "fr3_paper_h1_t226-tuned",
            "derived from fr3_paper_h1_t226, changed: controller.omega",
            ("fr3_paper_h1", ("study point #226",)),
        ),
        (
            "mine",
            "derived from fr3_paper_h1 (via study point #226), changed: trigger.alpha",
            ("fr3_paper_h1", ("study point #226", "user preset mine")),
        ),
        # a study started from a user preset: its trials keep the user preset's description
        (
            "mine_t12",
            "derived from fr3_paper_h1 (via study point #226, user preset mine), changed: trigger.alpha",
            ("fr3_paper_h1", ("study point #226", "user preset mine", "study point #12")),
        ),
        ("fr3_paper_h1_t3_t40", "", ("fr3_paper_h1", ("study point #3", "study point #40"))),
    ],
)
def test_the_lineage_is_read_back_from_the_description_or_the_name(name, description, expected):
    lin = lineage_of(variant(name, description))
    assert (lin.shipped, lin.via) == expected
    assert lin.origin == expected[1][-1]


@pytest.mark.parametrize(
    ("name", "description"),
    [("mine", "my own"), ("mine", "derived from nowhere_at_all, changed: x"), ("x_t5", "")],
)
def test_a_preset_naming_no_shipped_ancestor_has_no_lineage(name, description):
    assert lineage_of(variant(name, description)) is None


def test_changed_against_lists_every_setting_and_never_name_description_or_paper():
    base = load_preset("fr3_paper_h1")
    p = variant("other", "text", controller__gamma1=2.0, controller__gamma2=0.5, controller__T=3.0)
    assert list(changed_against(base, p)) == ["controller.T", "controller.gamma1", "controller.gamma2"]
    assert changed_against(base, p)["controller.gamma1"] == [1.0, 2.0]
    assert changed_against(base, base) == {}


def test_a_derived_description_names_the_shipped_preset_and_every_changed_field():
    point = variant("fr3_paper_h1_t226", "Paper case B", trigger__alpha=0.277, controller__omega=3.0)
    edited = variant("fr3_paper_h1_t226", "Paper case B", trigger__alpha=0.05, controller__omega=3.0)
    desc = derived_description(edited, parent=point)
    assert desc == "derived from fr3_paper_h1 (via study point #226), changed: controller.omega, trigger.alpha"
    # saved as a user preset and derived again, all eight changes listed: the link stays
    saved = variant("mine", desc, trigger__alpha=0.05, controller__omega=3.0)
    again = variant(
        "mine",
        desc,
        trigger__alpha=0.05,
        controller__omega=3.0,
        controller__rho=4.0,
        controller__gamma1=2.0,
        controller__gamma2=0.5,
        controller__T=3.0,
        trigger__beta0=0.03,
        trigger__h=0.002,
    )
    d2 = derived_description(again, parent=saved)
    assert d2.startswith("derived from fr3_paper_h1 (via study point #226, user preset mine), changed: ")
    listed = d2.split("changed: ")[1].split(", ")
    assert listed == [
        "controller.T",
        "controller.gamma1",
        "controller.gamma2",
        "controller.omega",
        "controller.rho",
        "trigger.alpha",
        "trigger.beta0",
        "trigger.h",
    ]
    assert derived_description(variant("fr3_copy", "derived from fr3_paper_h1")) == (
        "derived from fr3_paper_h1 (via user preset fr3_copy), no setting changed"
    )
    assert derived_description(variant("mine", "my own")) is None
