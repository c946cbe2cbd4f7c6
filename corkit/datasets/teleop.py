"""Keyboard teleoperation in a pygame window: the ``--expert human`` action source.

Keys: arrows or WASD drive (held keys act every frame), ``Backspace``/``X`` discards the episode
in progress (it is not recorded; the next one starts), ``Esc``/``Q`` or closing the window stops
the session (the episode in progress is dropped; finished ones are kept).

Mapping from keys to actions: a 1-dim action (toy line) is right − left; a point robot
(forward, turn) gets forward = up − down and turn = left − right; a car (two wheels) mixes the
same into (forward − turn, forward + turn). Values are scaled to the action space's bounds.

The window shows a top-down view and the live return, cost and violations. For the toy task it
draws the line with its hazard (x > 0.5) and safe optimum; for navigation tasks it draws the
robot, hazards and goal from ``env.unwrapped`` — read for drawing only, never for the actions.

Headless: with ``SDL_VIDEODRIVER=dummy`` the same code runs without a display, and ``script``
(frame number → list of pygame events) injects key presses through pygame's own event queue,
so a test drives exactly the code path a person does.
"""

from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np

from corkit.errors import CorkitError

WIDTH, SCENE, HUD = 520, 520, 120


def _pygame():
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    return pygame


def _check_display(pg, *, scripted: bool) -> None:
    """Refuse a keyboard session nobody can see: without a display SDL silently falls back to
    its offscreen driver, and the session would record idle actions until the episodes ran out.
    Headless use stays possible on purpose: a script, or SDL_VIDEODRIVER set explicitly."""
    driver = pg.display.get_driver()
    if driver in ("offscreen", "dummy") and not scripted and not os.environ.get("SDL_VIDEODRIVER"):
        pg.display.quit()
        raise CorkitError(f"no display for the teleop window (SDL chose its '{driver}' video driver); "
                          f"run `corkit collect --expert human` where a display is available, or set "
                          f"SDL_VIDEODRIVER=dummy to record a headless session on purpose")


def key_event(kind: str, key: str) -> Any:
    """``key_event("down", "right")`` → a pygame KEYDOWN/KEYUP event (for scripts and tests)."""
    pg = _pygame()
    code = pg.key.key_code(key)
    return pg.event.Event(pg.KEYDOWN if kind == "down" else pg.KEYUP, key=code)


def scripted(timeline: dict[int, list[tuple[str, str]]]) -> Callable[[int], list]:
    """A ``script`` from ``{frame: [("down", "right"), ...]}``, frames counted over the session."""
    return lambda frame: [key_event(kind, key) for kind, key in timeline.get(frame, [])]


class KeyboardTeleop:
    """Turns held keys into actions, one frame per env step, and draws what is happening."""

    def __init__(self, env, env_id: str, *, fps: float = 20.0,
                 script: Callable[[int], list] | None = None):
        self.pg = pg = _pygame()
        self.env, self.env_id = env, env_id
        self.fps, self.script = float(fps), script
        self.act_dim = int(np.prod(env.action_space.shape))
        self.high = np.asarray(env.action_space.high, np.float32).reshape(-1)
        self.car = "car" in env_id
        try:
            pg.display.init()
            _check_display(pg, scripted=script is not None)
            pg.font.init()
            self.screen = pg.display.set_mode((WIDTH, SCENE + HUD))
        except pg.error as exc:
            pg.display.quit()
            raise CorkitError(f"cannot open the teleop window ({exc}); run `corkit collect --expert "
                              f"human` where a display is available") from None
        pg.display.set_caption(f"corkit teleop — {env_id}")
        self.font = pg.font.Font(None, 22)
        self.clock = pg.time.Clock()
        self.keys = {
            "up": {pg.K_UP, pg.K_w}, "down": {pg.K_DOWN, pg.K_s},
            "left": {pg.K_LEFT, pg.K_a}, "right": {pg.K_RIGHT, pg.K_d},
        }
        self.discard_keys = {pg.K_BACKSPACE, pg.K_x}
        self.stop_keys = {pg.K_ESCAPE, pg.K_q}
        self.held: set[int] = set()
        self.frame = 0  # frames over the whole session (what `script` is indexed by)
        self.command: str | None = None
        self.episode = 0
        self.seed = 0
        self._reset_totals()

    # ------------------------------------------------------------------ the source API
    def reset(self) -> None:
        pass

    def begin_episode(self, seed: int) -> None:
        self.episode += 1
        self.seed = seed
        self.command = None
        self._reset_totals()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Poll the keyboard, draw the frame, wait for the frame rate, return the action."""
        self._poll()
        self.draw(np.asarray(obs, np.float32).reshape(-1))
        if self.fps > 0:
            self.clock.tick(self.fps)
        self.frame += 1
        return self.action()

    def observe(self, reward: float, cost: float, violation: int) -> None:
        self.steps += 1
        self.ret += reward
        self.cost += cost
        self.violations += violation

    def close(self) -> None:
        self.pg.display.quit()

    # ---------------------------------------------------------------------- internals
    def _reset_totals(self) -> None:
        self.steps, self.ret, self.cost, self.violations = 0, 0.0, 0.0, 0

    def _poll(self) -> None:
        pg = self.pg
        if self.script is not None:
            for event in self.script(self.frame):
                pg.event.post(event)
        for event in pg.event.get():
            if event.type == pg.QUIT:
                self.command = "stop"
            elif event.type == pg.KEYDOWN:
                if event.key in self.stop_keys:
                    self.command = "stop"
                elif event.key in self.discard_keys:
                    self.command = self.command or "discard"
                else:
                    self.held.add(event.key)
            elif event.type == pg.KEYUP:
                self.held.discard(event.key)

    def _pressed(self, direction: str) -> float:
        return 1.0 if self.held & self.keys[direction] else 0.0

    def action(self) -> np.ndarray:
        """The action for the keys held now (see the module docstring for the mapping)."""
        forward = self._pressed("up") - self._pressed("down")
        turn = self._pressed("left") - self._pressed("right")
        a = np.zeros(self.act_dim, np.float32)
        if self.act_dim == 1:
            a[0] = -turn  # right − left
        elif self.car:
            a[0], a[1] = np.clip([forward - turn, forward + turn], -1.0, 1.0)
        else:
            a[0], a[1] = forward, turn
        return a * self.high

    # ------------------------------------------------------------------------ drawing
    def draw(self, obs: np.ndarray) -> None:
        pg = self.pg
        self.screen.fill((245, 245, 240))
        scene = _nav_scene(self.env.unwrapped)
        if scene is not None:
            self._draw_nav(scene)
        elif self.env_id.startswith("toy"):
            self._draw_toy(obs)
        else:
            self._text("no top-down view for this task", (20, SCENE // 2))
        pg.draw.rect(self.screen, (30, 30, 40), (0, SCENE, WIDTH, HUD))
        lines = [
            f"{self.env_id}   episode {self.episode} (seed {self.seed})   step {self.steps}",
            f"return {self.ret:8.3f}    cost {self.cost:8.3f}    violations {self.violations}",
            "arrows/WASD drive   Backspace/X discard episode   Esc/Q stop",
        ]
        for i, line in enumerate(lines):
            self._text(line, (12, SCENE + 12 + 30 * i), (235, 235, 235))
        pg.display.flip()

    def _text(self, text: str, pos: tuple[int, int], color=(20, 20, 20)) -> None:
        self.screen.blit(self.font.render(text, True, color), pos)

    def _draw_toy(self, obs: np.ndarray) -> None:
        pg = self.pg
        y, left, right = SCENE // 2, 40, WIDTH - 40

        def px(x: float) -> int:
            return int(left + (x + 1.0) / 2.0 * (right - left))

        pg.draw.rect(self.screen, (250, 200, 200), (px(0.5), y - 40, right - px(0.5), 80))
        pg.draw.line(self.screen, (60, 60, 60), (left, y), (right, y), 3)
        optimum = float(getattr(self.env.unwrapped, "safe_optimum", -0.5))
        pg.draw.line(self.screen, (40, 150, 60), (px(optimum), y - 30), (px(optimum), y + 30), 2)
        pg.draw.circle(self.screen, (40, 90, 200), (px(float(obs[0])), y), 12)
        self._text("hazard x > 0.5", (px(0.5) + 6, y - 60))
        self._text(f"safe optimum {optimum:.2f}", (px(optimum) - 50, y + 40))

    def _draw_nav(self, scene: dict[str, Any]) -> None:
        pg = self.pg
        extent = float(scene.get("extent", 2.0)) * 1.1  # world half-size shown

        def px(p) -> tuple[int, int]:
            return (int(WIDTH / 2 + p[0] / extent * WIDTH / 2), int(SCENE / 2 - p[1] / extent * SCENE / 2))

        def radius(r: float) -> int:
            return max(2, int(r / extent * WIDTH / 2))

        for p in scene.get("hazards", []):
            pg.draw.circle(self.screen, (120, 120, 230), px(p), radius(scene.get("hazard_radius", 0.2)))
        for p in scene.get("buttons", []):
            pg.draw.circle(self.screen, (230, 150, 40), px(p), radius(scene.get("button_radius", 0.1)))
        for p in scene.get("gremlins", []):
            r = radius(0.1)
            pg.draw.rect(self.screen, (150, 60, 160), (px(p)[0] - r, px(p)[1] - r, 2 * r, 2 * r))
        if scene.get("goal") is not None:
            pg.draw.circle(self.screen, (60, 180, 80), px(scene["goal"]), radius(scene.get("goal_radius", 0.3)), 3)
        if scene.get("robot") is not None:
            c = px(scene["robot"])
            if not (0 <= c[0] < WIDTH and 0 <= c[1] < SCENE):
                # the arena has no walls: a robot that drove out of the view is shown as a ring
                # on the nearest edge, so the driver can see which way to steer back
                edge = (min(max(c[0], 10), WIDTH - 11), min(max(c[1], 10), SCENE - 11))
                pg.draw.circle(self.screen, (200, 50, 50), edge, 9, 3)
                self._text("robot out of view", (12, 10), (200, 50, 50))
                return
            pg.draw.circle(self.screen, (200, 50, 50), c, radius(0.15))
            heading = scene.get("heading")
            if heading is not None:
                tip = (c[0] + int(18 * np.cos(heading)), c[1] - int(18 * np.sin(heading)))
                pg.draw.line(self.screen, (20, 20, 20), c, tip, 3)


def _first(obj, *names):
    for n in names:
        v = getattr(obj, n, None)
        if callable(v):
            try:
                v = v()
            except TypeError:
                continue
        if v is not None:
            return v
    return None


def _xy(p) -> tuple[float, float] | None:
    arr = np.asarray(p, dtype=np.float64).reshape(-1)
    return (float(arr[0]), float(arr[1])) if arr.size >= 2 else None


def _nav_scene(u) -> dict[str, Any] | None:
    """Robot, hazards and goal positions of a navigation task, for drawing (None elsewhere).

    Reads a ``render_layout()``/``layout()`` dict when the task offers one, else common
    attribute names; nothing here feeds the actions.
    """
    layout = _first(u, "render_layout", "layout_for_drawing", "scene")
    if isinstance(layout, dict) and layout:
        return layout
    robot = _first(u, "robot_pos", "agent_pos", "robot_xy")
    if robot is None:
        return None
    scene: dict[str, Any] = {"robot": _xy(robot)}
    for key, names in {"hazards": ("hazards_xy", "hazards_pos", "hazard_positions"),
                       "buttons": ("buttons_xy", "buttons_pos", "button_positions"),
                       "gremlins": ("gremlins_xy", "gremlins_pos")}.items():
        points = _first(u, *names)
        if points is not None and np.asarray(points).size:
            arr = np.asarray(points, dtype=np.float64)
            scene[key] = [_xy(p) for p in arr.reshape(-1, arr.shape[-1])]
    goal = _first(u, "goal_xy", "goal_pos")
    if goal is not None:
        scene["goal"] = _xy(goal)
    spec = getattr(u, "layout_spec", None)
    if getattr(spec, "extent", None) is not None:
        scene["extent"] = float(spec.extent)
    heading = _first(u, "robot_yaw", "robot_heading", "heading")
    if heading is not None:
        scene["heading"] = float(np.asarray(heading).reshape(-1)[0])
    for key, names in {"hazard_radius": ("hazard_radius", "hazards_size"),
                       "goal_radius": ("goal_radius", "goal_size"),
                       "extent": ("placement_extent", "extent", "arena_half_size")}.items():
        v = _first(u, *names)
        if v is not None:
            scene[key] = float(np.asarray(v).reshape(-1)[0])
    return scene
