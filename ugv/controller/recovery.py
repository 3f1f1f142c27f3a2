"""What the UGV controller does when a phase goes wrong: the strategies.

``GiveUp`` is the paper's UGV: a B that never reports its triplet, a jam (no lower
neighbour), no signal or no progress ends the mission, and the outcome says why.
``Recover`` is the hardened mode's: such a phase is closed (its triplet switched off),
the UGV waits (exponential backoff; after a jam or while levels may still re-converge
it asks the field to re-flood first) and starts a new phase, up to a budget of
recoveries; a triplet whose fields vanish (an actuator crashed) counts as lost; B gets
longer to answer (it may ask its neighbours again) and each ``UGV_OFF`` goes twice.
``TakeTurns`` is the paper's UGV sharing the field with other UGVs: a node serves
one UGV at a time, so a jam, a silent B or a field that does not answer may be
another UGV's triplet holding the nodes needed; the UGV switches its phase off, waits
a seeded random while, and starts a new phase, up to a budget of turns.
The controller's configuration chooses one (``recovery_for``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wsan_nav.dbc import stream_id
from wsan_nav.firmware.prng import TURNS, XorShift32, mix_seed

if TYPE_CHECKING:
    from wsan_nav.ugv.controller.controller import ControllerConfig, UgvController


class GiveUp:
    """The paper's behaviour: nothing is retried beyond the request's own retries."""

    repeats = 1  # UGV_OFF frames per switch-off

    def recover(self, why: str) -> bool:
        """A failed phase: False, the mission ends."""
        return False

    def resettle(self, why: str) -> bool:
        """No level at all, or no progress: False, the mission ends."""
        return False

    def no_reply(self) -> bool:
        """Nobody answered the request, however often asked: False, the mission ends."""
        return False

    def on_triplet(self) -> None:
        """A new triplet actuates."""

    def triplet_lost(self, dark: bool) -> bool:
        """A sample set with an active channel dark at every listener: ignored."""
        return False


class Recover:
    """Hardened: end the phase, not the mission, within a budget of recoveries."""

    def __init__(self, controller: UgvController, config: ControllerConfig) -> None:
        self.controller, self.config = controller, config
        self.repeats = config.repeats
        self.recovered = 0
        self._dark_sets = 0

    def recover(self, why: str) -> bool:
        if not self._spend():
            return False
        controller = self.controller
        if why == "b_silent":  # no phase record to close: whatever B switched on
            controller.switch_off_b()  # (B may have, and lost its NB_IDS)
        else:
            controller.close_phase(f"recovery:{why}")
        wait = self.config.backoff_ms * (1 << min(3, self.recovered - 1))
        if why == "jammed":  # no lower neighbour: levels are stale somewhere
            controller.request_reflood()
            wait = max(wait, self.config.reflood_wait_ms)
        controller.next_phase_after(wait)
        return True

    def resettle(self, why: str) -> bool:
        """Levels may still be re-converging after failures: ask again, wait, retry."""
        if not self._spend():
            return False
        self.controller.request_reflood()
        self.controller.back_off(self.config.resettle_ms)
        return True

    def no_reply(self) -> bool:
        """Nobody answered, however often asked: alone, the mission ends as the paper's;
        beside other UGVs, the nodes in range may all be busy: wait and ask again."""
        if self.config.ugvs == 1 or not self._spend():
            return False
        self.controller.next_phase_after(self.config.backoff_ms * (1 << min(3, self.recovered - 1)))
        return True

    def on_triplet(self) -> None:
        self._dark_sets = 0

    def triplet_lost(self, dark: bool) -> bool:
        """A triplet dark for ``vanish_sets`` sample sets in a row is lost: recover."""
        self._dark_sets = self._dark_sets + 1 if dark else 0
        return self._dark_sets >= self.config.vanish_sets and self.recover("triplet_lost")

    def _spend(self) -> bool:
        if self.recovered >= self.config.recoveries:
            return False
        self.recovered += 1
        return True


class TakeTurns(GiveUp):
    """The paper's UGV beside other UGVs: wait for the busy nodes, within ``turns``."""

    def __init__(self, controller: UgvController, config: ControllerConfig) -> None:
        self.controller, self.config = controller, config
        self.waited = 0
        self._draws = XorShift32(mix_seed(config.seed, stream_id(config.ugv_id), TURNS))

    def recover(self, why: str) -> bool:
        """A jam or a silent B: switch the phase off and try again after a while (a
        silent B may have switched a triplet on and lost its ``NB_IDS``: off it goes)."""
        if not self._turn():
            return False
        if why == "b_silent":  # no phase record to close: whatever B switched on
            self.controller.switch_off_b()
        else:
            self.controller.close_phase(f"recovery:{why}")
        self.controller.next_phase_after(self._wait_ms())
        return True

    def no_reply(self) -> bool:
        """Every node in range busy with another UGV (or none there): ask again later."""
        if not self._turn():
            return False
        self.controller.next_phase_after(self._wait_ms())
        return True

    def _turn(self) -> bool:
        if self.waited >= self.config.turns:
            return False
        self.waited += 1
        return True

    def _wait_ms(self) -> int:
        """One to four ``turn_ms``: two UGVs that collided do not retry in step."""
        return self.config.turn_ms * (1 + self._draws.below(4))


def ids_wait_ms(config: ControllerConfig) -> int:
    """How long the UGV waits for B's ``NB_IDS`` after each ``UGV_NB_ON``: twice as long
    when hardened, where B may ask its neighbours several times. Scenarios record it:
    ``trace verify`` tells a silent B's switch-off from a jammed triplet's by it."""
    return 2 * config.ids_timeout_ms if config.hardened else config.ids_timeout_ms


def recovery_for(controller: UgvController, config: ControllerConfig) -> GiveUp:
    """The strategy the controller's configuration chooses."""
    if config.hardened:
        return Recover(controller, config)
    return TakeTurns(controller, config) if config.ugvs > 1 else GiveUp()
