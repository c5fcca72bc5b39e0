"""Car firmware (MicroPython, micro:bit on a Yahboom micro:bit Smart Robot Car).

Radio packets in -> ``protocol.Decoder`` -> frames for this car's id (or broadcast 255) ->
wheel speeds on the Yahboom expansion board. A watchdog stops the motors when no valid command
for this car has arrived for ``timeout_ms`` (300 ms), so a car whose host or bridge dies stops
by itself. The watchdog is checked after every radio packet, and one ``step`` reads at most
``MAX_PACKETS_PER_STEP`` packets, so a steady stream of other cars' frames cannot delay the
stop (it fires at 300 ms whatever arrives). A frame of another protocol version stops the car
and is shown on its LEDs (``CarController.refused_version``): a car with old firmware refuses a
newer host loudly, and a packet of the unversioned version-1 frames (an old bridge) is shown
as version 1.

Motor driver: the Yahboom expansion board drives both motors through a PCA9685 16-channel PWM
chip on the micro:bit I2C bus. Values below come from Yahboom's own MakeCode extension for this
car (github.com/lzty634158/yahboom_mbit_en, main.ts, namespace ``mbit_Robot``): PCA9685 at I2C
address 0x41, MODE1 = 0x00, PRESCALE = 0xFE, LED0_ON_L = 0x06 (+4 per channel), PWM frequency
50 Hz; left motor forward = channel 12, backward = 13; right motor forward = channel 15,
backward = 14 (``Car_run`` / ``Car_back`` / ``Car_spinleft``); duty 0..4095, with 350 as the
smallest non-zero duty Yahboom uses (``if (speed1 <= 350) speed1 = 350``).

Nothing here is pure-host Python: no type annotations, no f-strings, no dataclasses.
"""

try:
    from mrt_deploy import protocol  # host: tests import the logic from the package
except ImportError:
    import protocol  # micro:bit: protocol.py copied beside this file

PCA9685_ADDR = 0x41
MODE1 = 0x00
PRESCALE = 0xFE
LED0_ON_L = 0x06
PWM_FREQ_HZ = 50
PWM_MAX = 4095
PWM_MIN_MOVING = 350
LEFT_FORWARD_CH = 12
LEFT_BACKWARD_CH = 13
RIGHT_FORWARD_CH = 15
RIGHT_BACKWARD_CH = 14

# MAX_SPEED_MM_S [mm/s]: the wheel speed that maps to full duty (PWM_MAX). The motors run open
# loop (no encoders; the thesis, sec. 4.4, notes that the car's speed "doesn't match exactly to
# the command speed" for this reason), so a commanded speed s becomes the duty
#     duty = PWM_MIN_MOVING + (PWM_MAX - PWM_MIN_MOVING) * |s| / MAX_SPEED_MM_S   (clipped to PWM_MAX)
# and MAX_SPEED_MM_S is the one number that ties mm/s to duty. 300 mm/s is a PLACEHOLDER: neither
# the thesis (sec. 3.2 names the car, not its speed; sec. 4.4 only says its normal speed is too
# fast for the arena) nor Yahboom's extension publishes it.
# Calibrate each car on the arena floor, battery charged:
#   1. `mrt-deploy drive --port /dev/ttyACM0 --robot ID --left 150 --right 150 --seconds 2`
#      (straight ahead at a mid-range speed), and measure the distance d [mm] it covered (tape
#      or `mrt-deploy detect` on frames before and after); the real speed is d / 2 s.
#   2. Under the duty formula above the real speed is s * (true full-duty speed) / MAX_SPEED_MM_S,
#      so set MAX_SPEED_MM_S_new = MAX_SPEED_MM_S_old * (d / 2 s) / 150 mm/s (a car that went
#      faster than commanded gets a larger value, hence less duty); flash, and repeat once to check.
#      Check a low speed (e.g. 50 mm/s) as well: if it is far off, PWM_MIN_MOVING (the duty at
#      which the wheels start to turn) needs adjusting for this car.
#   3. Drive with --left 150 --right -150: a car that turns in place with equal wheel speeds
#      has matched motors; otherwise calibrate per wheel (give YahboomMotors a max_speed per side).
# Keep the host's wheel saturation (mrt_envs.dynamics.RobotConfig.wheel_max_mm_s, 300 mm/s) at or
# below the calibrated MAX_SPEED_MM_S, or commands above it all map to full duty.
MAX_SPEED_MM_S = 300
WATCHDOG_TIMEOUT_MS = 300
MAX_PACKETS_PER_STEP = 4
DEFAULT_ROBOT_ID = 0


class YahboomMotors:
    """Both wheels of the Yahboom car through its PCA9685 (see the module docstring).

    ``i2c`` needs ``write(addr, buf)`` (``microbit.i2c``); ``clock`` needs ``sleep_ms(ms)``.
    """

    def __init__(self, i2c, clock, max_speed_mm_s=MAX_SPEED_MM_S, min_pwm=PWM_MIN_MOVING):
        if max_speed_mm_s <= 0:
            raise ValueError("max_speed_mm_s must be > 0, got " + str(max_speed_mm_s))
        self.i2c = i2c
        self.clock = clock
        self.max_speed_mm_s = max_speed_mm_s
        self.min_pwm = min_pwm
        self._init_pca9685()
        self.stop()

    def _write_reg(self, reg, value):
        self.i2c.write(PCA9685_ADDR, bytes([reg, value]))

    def _init_pca9685(self):
        # prescale = 25 MHz / (4096 * f) - 1; it can only be written while the chip sleeps.
        prescale = int(25000000 / (4096 * PWM_FREQ_HZ) - 1 + 0.5)
        self._write_reg(MODE1, 0x10)  # sleep
        self._write_reg(PRESCALE, prescale)
        self._write_reg(MODE1, 0x00)  # wake
        self.clock.sleep_ms(5)  # oscillator start-up (> 500 us)
        self._write_reg(MODE1, 0xA1)  # restart, register auto-increment, all-call

    def _set_pwm(self, channel, off):
        reg = LED0_ON_L + 4 * channel
        self.i2c.write(PCA9685_ADDR, bytes([reg, 0, 0, off & 0xFF, (off >> 8) & 0xFF]))

    def duty_for(self, speed_mm_s):
        """Duty 0..4095 for a wheel speed magnitude [mm/s]; below 1 mm/s the wheel is off."""
        speed = abs(speed_mm_s)
        if speed < 1:
            return 0
        duty = self.min_pwm + (PWM_MAX - self.min_pwm) * speed / self.max_speed_mm_s
        if duty > PWM_MAX:
            duty = PWM_MAX
        return int(duty)

    def _wheel(self, forward_ch, backward_ch, speed_mm_s):
        duty = self.duty_for(speed_mm_s)
        if speed_mm_s >= 0:
            self._set_pwm(backward_ch, 0)
            self._set_pwm(forward_ch, duty)
        else:
            self._set_pwm(forward_ch, 0)
            self._set_pwm(backward_ch, duty)

    def set_speeds(self, left_mm_s, right_mm_s):
        self._wheel(LEFT_FORWARD_CH, LEFT_BACKWARD_CH, left_mm_s)
        self._wheel(RIGHT_FORWARD_CH, RIGHT_BACKWARD_CH, right_mm_s)

    def stop(self):
        for ch in (LEFT_FORWARD_CH, LEFT_BACKWARD_CH, RIGHT_FORWARD_CH, RIGHT_BACKWARD_CH):
            self._set_pwm(ch, 0)


class CarController:
    """Radio frames -> motor speeds for one car, with the 300 ms watchdog.

    ``radio`` needs ``receive_bytes()`` (None when empty); ``motors`` needs
    ``set_speeds(left_mm_s, right_mm_s)`` and ``stop()``; ``clock`` needs ``ticks_ms()`` and
    ``ticks_diff(new, old)`` (``utime`` has both). Call ``step()`` in the main loop.
    """

    def __init__(self, robot_id, radio, motors, clock, timeout_ms=WATCHDOG_TIMEOUT_MS):
        # bool is an int subclass: True would be robot 1.
        if (isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 0
                or robot_id >= protocol.BROADCAST_ID):
            raise ValueError("robot_id must be an int in 0..254 (255 is the broadcast id), got "
                             + repr(robot_id))
        self.robot_id = robot_id
        self.radio = radio
        self.motors = motors
        self.clock = clock
        self.timeout_ms = timeout_ms
        self.decoder = protocol.Decoder()
        self.left_mm_s = 0
        self.right_mm_s = 0
        self.last_command_ms = clock.ticks_ms()
        self.moving = False
        self.commands = 0
        self.watchdog_stops = 0
        self.refused_version = None  # the protocol version of a refused frame, if any
        motors.stop()

    def _apply(self, frame):
        self.left_mm_s = frame.left_mm_s
        self.right_mm_s = frame.right_mm_s
        self.last_command_ms = self.clock.ticks_ms()
        self.commands += 1
        if frame.is_stop():
            self.motors.stop()
            self.moving = False
        else:
            self.motors.set_speeds(frame.left_mm_s, frame.right_mm_s)
            self.moving = True

    def _stop(self):
        self.motors.stop()
        self.left_mm_s = 0
        self.right_mm_s = 0
        self.moving = False

    def _watchdog(self):
        if self.moving:
            silent_ms = self.clock.ticks_diff(self.clock.ticks_ms(), self.last_command_ms)
            if silent_ms >= self.timeout_ms:
                self._stop()
                self.watchdog_stops += 1

    def step(self):
        for _ in range(MAX_PACKETS_PER_STEP):
            packet = self.radio.receive_bytes()
            if packet is None:
                break
            foreign = self.decoder.foreign_versions
            for frame in self.decoder.feed(packet):
                if frame.robot_id == self.robot_id or frame.robot_id == protocol.BROADCAST_ID:
                    self._apply(frame)
            if self.decoder.foreign_versions != foreign:
                self.refused_version = self.decoder.last_foreign_version
                if self.moving:
                    self._stop()
            elif self.refused_version is None and protocol.looks_like_legacy(packet):
                self.refused_version = 1  # an old bridge: unversioned frames
                if self.moving:
                    self._stop()
            self._watchdog()
        self._watchdog()


def read_robot_id(path="robot_id.txt", default=DEFAULT_ROBOT_ID):
    """This car's id from a one-line file on the micro:bit (see firmware/__init__.py)."""
    try:
        with open(path) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return default


def main():
    from microbit import display, i2c
    import radio
    import utime

    robot_id = read_robot_id()
    display.show(str(robot_id))
    radio.config(group=protocol.RADIO_GROUP, length=protocol.RADIO_PACKET_LEN)
    radio.on()
    car = CarController(robot_id, radio, YahboomMotors(i2c, utime), utime)
    shown = None
    while True:
        car.step()
        if car.refused_version is not None and car.refused_version != shown:
            # A host of another protocol version: refuse loudly (the car stays stopped).
            display.scroll("HOST V" + str(car.refused_version) + "?", wait=False)
            shown = car.refused_version
        utime.sleep_ms(2)
