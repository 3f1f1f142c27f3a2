"""``wsan trace verify``'s exit statuses and what each says of the run (a light module:
``--help`` shows them without importing the verifier)."""

from __future__ import annotations

VERIFIED, FAILED, BAD_INPUT, NOT_IN_FULL = 0, 1, 2, 3
EXIT_MEANINGS = {
    VERIFIED: "verified: every check passed (a SKIP or a WARN allowed)",
    FAILED: "failed: a check FAILed (with --strict: or was SKIP or UNCHECKED)",
    BAD_INPUT: "bad input: a file or an option that cannot be used; nothing was verified",
    NOT_IN_FULL: "not verified in full: nothing failed, but a check is UNCHECKED",
}
