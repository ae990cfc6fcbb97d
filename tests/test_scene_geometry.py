"""The one rule for where a block rests (``scene_geometry.block_support``), shared by the expert and the chains."""

import pytest

from lerobot_spil.envs.calvin.chains import symbolic_state_from_info
from lerobot_spil.envs.calvin.scene_geometry import BLOCK_SUPPORTS, block_support

BLOCKS = ("block_red", "block_blue", "block_pink")


@pytest.mark.parametrize(
    ("contacts", "expected"),
    [
        ({("table", "base_link")}, "table"),
        ({("table", "drawer_link"), ("robot", "base_link")}, "drawer"),  # held inside the drawer: still the drawer
        ({("table", "plank_link")}, "slider"),
        ({("robot", "base_link")}, "grasped"),
        ({("block_blue", "base_link")}, "stacked"),
        ({("block_blue", "base_link"), ("robot", "base_link")}, "stacked"),
        ({("block_blue", "base_link"), ("table", "base_link")}, "table"),  # leaning on a block, on the desk
        ({("table", "slide_link")}, "table"),  # against the sliding door: the expert used to say "air" here
        ({("floor", "base_link")}, "floor"),
        (set(), "air"),
    ],
)
def test_block_support(contacts, expected):
    assert expected in BLOCK_SUPPORTS
    assert block_support(contacts, BLOCKS) == expected


def _info(contacts_by_block, x=0.0):
    return {
        "scene_info": {
            "lights": {"led": {"logical_state": 0}, "lightbulb": {"logical_state": 1}},
            "doors": {"base__slide": {"current_state": 0.0}, "base__drawer": {"current_state": 0.2}},
            "movable_objects": {
                name: {"contacts": contacts_by_block.get(name, {("table", "base_link")}), "current_pos": (x, 0.1, 0.46)}
                for name in BLOCKS
            },
        }
    }


@pytest.mark.parametrize(
    ("contacts", "place"),
    [
        ({("table", "slide_link")}, "table"),
        ({("robot", "base_link")}, "grasped"),
        ({("table", "drawer_link")}, "drawer"),
        ({("floor", "base_link")}, "table"),
        (set(), "table"),
    ],
)
def test_symbolic_state_uses_the_same_rule(contacts, place):
    state = symbolic_state_from_info(_info({"block_red": contacts}), "D")
    assert state["red_block"] == place
    assert state["grasped"] == int(place == "grasped")
    assert state["drawer"] == "open" and state["lightbulb"] == 1


def test_stacked_block_marks_the_one_below():
    info = _info({"block_red": {("block_pink", "base_link")}})
    state = symbolic_state_from_info(info, "D")
    assert (state["red_block"], state["pink_block"], state["blue_block"]) == ("stacked_top", "stacked_bottom", "table")
