"""The brake PWM as the rig's driver sees a duty value."""

PWM_BITS = 12
PWM_LEVELS = (1 << PWM_BITS) - 1  # 4095 steps between 0 and full duty


def quantise_duty(duty: float) -> float:
    """Duty in [0, 1] rounded to the 12-bit PWM register."""
    return round(min(max(duty, 0.0), 1.0) * PWM_LEVELS) / PWM_LEVELS
