"""The operator console, driven by keys through Textual's Pilot (no network here)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from console_helpers import text_of, train, wait_for
from textual.widgets import Input, TabbedContent

from gridcourier.console.app import ConsoleApp
from gridcourier.console.editing import CourseDraft
from gridcourier.console.help_screen import KEYS
from gridcourier.console.result_panel import ResultPanel
from gridcourier.console.settings import ConsoleSettings, load_settings
from gridcourier.errors import ConfigError, CourseError
from gridcourier.grid import Course
from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.course import load_course

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def small() -> Course:
    return Course(rows=4, cols=5, source=(0, 0), destination=(3, 4), name="small")


async def test_edit_a_course_by_keys_undo_redo_save_and_open(tmp_path: Path) -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        # right, down twice with hjkl and arrows; toggle two obstacles
        await pilot.press("l", "j", "space", "right", "space")
        assert app.draft.obstacles == {(1, 1), (1, 2)}
        await pilot.press("space")                    # toggles back off
        assert app.draft.obstacles == {(1, 1)}
        await pilot.press("down", "down", "s")        # source to [3, 2]
        assert app.draft.source == (3, 2)
        await pilot.press("up", "up", "up", "d")      # destination to [0, 2]
        assert app.draft.destination == (0, 2)
        await pilot.press("u")
        assert app.draft.destination == (3, 4)
        await pilot.press("y")
        assert app.draft.destination == (0, 2)
        assert "[0,2]" in text_of(app, "#status")
        # ctrl+s asks for a file (no path yet); the write is atomic and round-trips
        target = tmp_path / "drawn.json"
        await pilot.press("ctrl+s")
        app.screen.query_one("#path", Input).value = str(target)
        await pilot.press("enter")
        await pilot.pause()
        saved = load_course(target)
        assert saved.source == (3, 2) and saved.destination == (0, 2) and saved.obstacles == {(1, 1)}
        assert not list(tmp_path.glob("*.tmp*"))
        # open another course with ctrl+o
        await pilot.press("ctrl+o")
        app.screen.query_one("#path", Input).value = str(EXAMPLES / "warehouse.txt")
        await pilot.press("enter")
        await pilot.pause()
        assert app.draft.name == "warehouse" and app.draft.rows == 6
        assert app.grid.virtual_size.width == 2 * app.draft.cols


async def test_blocking_the_source_or_opening_a_bad_file_is_a_notice_not_a_crash(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"rows": 0}')
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("space")                    # the cursor starts on the source
        assert app.draft.obstacles == frozenset()
        await pilot.press("ctrl+o")
        app.screen.query_one("#path", Input).value = str(bad)
        await pilot.press("enter")
        await pilot.pause()
        messages = [n.message for n in app._notifications]
        assert any("source" in m for m in messages)
        assert any("cannot open" in m and "missing field" in m for m in messages)
        assert app.draft.rows == 4                    # nothing lost


async def test_new_course_dialog_makes_a_random_solvable_course() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("n")
        screen = app.screen
        for name, value in (("rows", "30"), ("cols", "40"), ("density", "0.25"), ("seed", "7")):
            screen.query_one(f"#new-{name}", Input).value = value
        await pilot.press("enter")
        await pilot.pause()
        assert (app.draft.rows, app.draft.cols) == (30, 40)
        assert len(app.draft.obstacles) == round(0.25 * (30 * 40 - 2))
        assert shortest_length(app.draft.course()) is not None
        # a bad size is shown in the dialog, which stays open
        await pilot.press("n")
        app.screen.query_one("#new-rows", Input).value = "9999"
        await pilot.press("enter")
        await pilot.pause()
        assert "rows must be between 1 and 1024" in text_of(app, "#error")
        await pilot.press("escape")
        assert app.draft.rows == 30


async def test_train_both_learners_to_the_optimal_path_and_compare() -> None:
    course = load_course(EXAMPLES / "warehouse.txt")
    app = ConsoleApp(course, settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await train(pilot, app, "q")
        q = app.results["q"]
        assert q.optimal and q.path_length == shortest_length(course)
        assert "optimal" in text_of(app, "#q-progress")
        assert app.grid.overlay.path                  # the path is drawn on the grid
        await train(pilot, app, "dqn", timeout_s=120)
        dqn = app.results["dqn"]
        assert dqn.optimal
        curve = app.query_one("#panel-dqn").curve    # the learning curve was drawn as it trained
        assert curve
        assert app.query_one("#side").active == "tab-dqn"  # type: ignore[attr-defined]
        await pilot.pause()
        drawn, room = app.query_one("#dqn-curve"), app.query_one("#panel-dqn").size.width
        # one column a report, not a few reports stretched into one solid block
        assert 0 < drawn.size.width == min(len(curve), 200, room)
        assert set(app.query_one("#result", ResultPanel).compared) == {"q", "dqn"}
        summary = text_of(app, "#summary")
        assert f"{dqn.path_length} moves, shortest {q.bfs_length}: optimal" in summary
        assert "FORWARD" in summary and "array [" in summary
        # editing makes the plan stale: the result says so and publishing is refused
        await pilot.press("escape", "l", "l", "l", "l", "l", "l", "l", "space")
        assert "retrain before publishing" in text_of(app, "#summary")


async def test_hyperparameters_are_editable_and_validated() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        assert app.query_one("#q-gamma", Input).value == "auto"
        app.query_one("#q-n_agents", Input).value = "-3"
        await pilot.press("1")
        await pilot.pause()
        assert "n_agents is out of range: -3" in text_of(app, "#q-progress")
        app.query_one("#q-n_agents", Input).value = "64"
        app.query_one("#q-seed", Input).value = "5"
        await train(pilot, app, "q")
        config = app.results["q"].config
        assert config["n_agents"] == 64 and config["seed"] == 5
        assert config["gamma"] == 0.99  # "auto", as chosen for this course


async def test_cancel_stops_a_long_dqn_run() -> None:
    from gridcourier.rl.generate import random_course

    app = ConsoleApp(random_course(80, 80, 0.2, seed=2), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("2")
        await wait_for(pilot, lambda: "episode" in text_of(app, "#dqn-progress"), 60, "progress")
        await pilot.press("c")
        await wait_for(pilot, lambda: not app.panel("dqn").running, 30, "cancel")
        assert app.results["dqn"].cancelled
        assert "cancelled" in text_of(app, "#dqn-progress")


async def test_without_torch_dqn_says_so_and_q_learning_still_works() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("2")
        await pilot.pause()
        assert "torch is not installed" in text_of(app, "#dqn-progress")
        assert "dqn" not in app.results
        await train(pilot, app, "q")
        assert app.results["q"].optimal


async def test_publish_without_a_target_or_a_plan_explains_why() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("p")
        await train(pilot, app, "q")
        await pilot.press("p")
        await pilot.press("x")
        await pilot.pause()
        messages = [n.message for n in app._notifications]
        assert any("train first" in m for m in messages)
        assert any("nowhere to publish" in m for m in messages)
        assert any("no broker configured" in m for m in messages)


async def test_help_screen_lists_every_binding_and_palette_has_the_actions() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("question_mark")
        await pilot.pause()
        assert type(app.screen).__name__ == "HelpScreen"
        listed = " ".join(k for _, keys in KEYS for k, _ in keys)
        for binding in [*ConsoleApp.BINDINGS, *app.grid.BINDINGS]:
            for key in binding.key.split(","):  # type: ignore[union-attr]
                shown = {"question_mark": "?", "space": "space", "up": "arrows", "down": "arrows",
                         "left": "arrows", "right": "arrows", "pageup": "page up", "pagedown": "page down",
                         "home": "home", "end": "end", "minus": "-", "plus": "+", "equals_sign": "=",
                         "full_stop": ".", "left_square_bracket": "[",
                         "right_square_bracket": "]"}.get(key, key)
                assert shown in listed, key
        await pilot.press("escape")
        titles = [c.title for c in app.get_system_commands(app.screen)]
        for title in ("Train Q-learning", "Train DQN", "Publish plan", "E-stop robot", "Export picture",
                          "New job", "Confirm stop", "Go to"):
            assert title in titles


@pytest.mark.parametrize("size", [(80, 24), (60, 16), (30, 10)])
async def test_small_terminals_still_work(size: tuple[int, int]) -> None:
    app = ConsoleApp(load_course(EXAMPLES / "warehouse.txt"), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=size) as pilot:
        await pilot.press("right", "space")
        await train(pilot, app, "q")
        assert app.results["q"].optimal


async def test_200x200_course_scrolls_to_the_cursor() -> None:
    from gridcourier.rl.generate import random_course

    app = ConsoleApp(random_course(200, 200, 0.2, seed=3), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(pilot, lambda: app.grid.zoom > 1, 5, "the whole map on screen")
        while app.grid.zoom > 1:
            await pilot.press("plus")
        for _ in range(3):
            await pilot.press("pagedown")
        await pilot.press("end")
        assert app.grid.cursor == (30, 199)
        assert app.grid.scroll_offset.x > 300 and app.grid.scroll_offset.y > 10


async def test_export_svg_has_the_course_and_path(tmp_path: Path) -> None:
    app = ConsoleApp(load_course(EXAMPLES / "warehouse.txt"), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await train(pilot, app, "q")
        out = tmp_path / "run.svg"
        await pilot.press("ctrl+e")
        app.screen.query_one("#path", Input).value = str(out)
        await pilot.press("enter")
        await pilot.pause()
    svg = out.read_text()
    assert svg.startswith("<svg") and svg.count('class="obstacle"') == len(app.draft.obstacles)
    assert f"plan {app.results['q'].path_length} moves" in svg


def test_settings_from_file_env_and_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "console.toml"
    path.write_text('mqtt = "mqtt://file:1883"\nrobot = "from-file"\n')
    monkeypatch.delenv("GRIDCOURIER_MQTT", raising=False)
    monkeypatch.setenv("GRIDCOURIER_ROBOT", "from-env")
    s = load_settings(path, jsonblob="http://flag/api/jsonBlob")
    assert (s.mqtt, s.robot, s.jsonblob) == ("mqtt://file:1883", "from-env", "http://flag/api/jsonBlob")
    assert load_settings(path, robot="flag").robot == "flag"
    path.write_text('colour = "red"\n')
    with pytest.raises(ConfigError, match="unknown key 'colour'"):
        load_settings(path)
    with pytest.raises(ConfigError, match="jsonblob URL must start with http"):
        ConsoleSettings(jsonblob="ftp://x")


async def test_settings_dialog_applies_and_saves(tmp_path: Path) -> None:
    where = tmp_path / "cfg" / "console.toml"
    app = ConsoleApp(small(), settings=ConsoleSettings(), settings_path=where, torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("o")
        app.screen.query_one("#set-robot", Input).value = "bot/7"
        await pilot.press("enter")
        await pilot.pause()
        assert "robot id must be" in text_of(app, "#error")
        app.screen.query_one("#set-robot", Input).value = "bot-7"
        app.screen.query_one("#set-jsonblob", Input).value = "http://127.0.0.1:9/api/jsonBlob"
        await pilot.press("enter")
        await pilot.pause()
        assert app.settings.robot == "bot-7"
    assert load_settings(where).robot == "bot-7"


def test_draft_refuses_to_block_the_source_and_bounds_undo() -> None:
    draft = CourseDraft(small())
    with pytest.raises(CourseError, match="is the source"):
        draft.toggle_obstacle((0, 0))
    for i in range(600):
        draft.toggle_obstacle((1, 1)) if i % 2 else draft.toggle_obstacle((2, 2))
    undone = 0
    while draft.undo():
        undone += 1
    assert undone == 500


async def test_tabs_switch_to_the_learner_being_trained() -> None:
    app = ConsoleApp(small(), settings=ConsoleSettings(), torch_present=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await train(pilot, app, "q")
        assert app.query_one("#side", TabbedContent).active == "tab-q"
        await train(pilot, app, "dqn", timeout_s=60)
        assert app.query_one("#side", TabbedContent).active == "tab-dqn"
        assert json.loads(json.dumps(app.results["dqn"].summary()))["optimal"]


def test_moves_are_decoded_from_the_robot_heading() -> None:
    from gridcourier.console.result_panel import moves_text
    from gridcourier.grid import Direction

    down_right = [Direction.DOWN, Direction.RIGHT]
    assert moves_text(down_right).splitlines()[0] == "FORWARD LEFT FORWARD"
    assert moves_text(down_right, Direction.RIGHT).splitlines()[0] == "RIGHT FORWARD LEFT FORWARD"
    assert moves_text(down_right, Direction.UP).startswith("U-TURN FORWARD")
    assert moves_text([]).startswith("(none")


async def test_a_floor_plan_opens_whole_zooms_follows_and_draws_every_robot() -> None:
    """On a floor plan the console opened on a wall corner, with no zoom-out, no overview, no
    follow-the-robot; it drew neither the other robots nor the job's legs."""
    from gridcourier.console.course_grid import ZOOMS
    from gridcourier.console.jobs_panel import SentJob
    from gridcourier.grid import Direction
    from gridcourier.protocol import RobotState
    from gridcourier.rl.generate import random_course

    course = random_course(300, 240, 0.2, seed=5)
    app = ConsoleApp(course, settings=ConsoleSettings(robot="me"), torch_present=True)
    async with app.run_test(size=(100, 30)) as pilot:
        grid = app.grid
        await wait_for(pilot, lambda: grid.zoom > 1, 5, "the whole map on screen")
        assert grid.virtual_size.width <= grid.size.width and grid.virtual_size.height <= grid.size.height
        fit = grid.zoom
        await pilot.press("minus")                        # no further out than the whole map
        assert grid.zoom == fit
        await pilot.press("plus", "plus")
        assert grid.zoom == ZOOMS[ZOOMS.index(fit) - 2]
        await pilot.press("0")
        assert grid.zoom == fit
        # a block of all obstacles is solid; a free block is a dot
        line = "".join(s.text for s in grid.render_line(0))
        assert "██" in line or "▓▓" in line or "▒▒" in line
        # robots: the watched one and another; the job the console sent is drawn as its route
        now = app.clock()
        for rid, cell in (("me", (150, 120)), ("other", (10, 10))):
            app.book.apply(rid, "online", now)
            app.book.apply(rid, RobotState(state="driving", cell=cell, heading=Direction.RIGHT,
                                           job_id="j1" if rid == "me" else None, stop=0, stops=1), now)
        route = tuple((150, c) for c in range(120, 140))
        app.sent_jobs.append(SentJob("j1", "me", ("dock",), 19, now, route))
        await pilot.press("plus")  # in closer: the robot and route are larger than the blocks
        app._robot_dirty = True
        app._redraw_robot_now()
        assert grid.overlay.others == {(10, 10): Direction.RIGHT}
        assert len(grid.overlay.legs) == 19
        await pilot.press("F")                                   # follow
        app._robot_dirty = True
        app._redraw_robot_now()
        await pilot.pause()
        z = grid.zoom
        middle = grid.scroll_offset.y + grid.size.height // 2
        assert abs(middle - 150 // z) <= 1
        text = "\n".join("".join(s.text for s in grid.render_line(y)) for y in range(grid.size.height))
        assert "▶" in text and "→" in text
        # and the keys for the tabs
        await pilot.press("right_square_bracket")
        assert app.query_one("#side").active == "tab-dqn"  # type: ignore[attr-defined]
        await pilot.press("left_square_bracket", "left_square_bracket")
        assert app.query_one("#side").active == "tab-jobs"  # type: ignore[attr-defined]
