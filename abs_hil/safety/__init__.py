"""One cycle's decisions and the safe state: ControlCycle, the supervisor, the arm gate, the safe
stop and the identification programs. The mutation-tested core (make mutation)."""
