"""System identification of an arm: recordings in, the twin fitted to them, the twin reported
against them, and controllers transferred from the twin to the arm."""
