"""MicroPython programs for the micro:bits (bridge and cars).

``bridge.py`` runs on the micro:bit plugged into the host (USB serial in, radio out) and
``car.py`` on each Yahboom car (radio in, motors out). Both import ``protocol``; on the micro:bit
that file must sit beside them. With MicroPython flashed on the board (``uflash``), copy::

    ufs put mrt_deploy/protocol.py protocol.py
    ufs put mrt_deploy/firmware/car.py car.py          # or bridge.py on the bridge
    echo "import car; car.main()" > main.py && ufs put main.py main.py
    echo 0 > robot_id.txt && ufs put robot_id.txt       # cars only: this car's robot id

(``ufs`` is the command of the ``microfs`` package.) The logic classes take their ``radio``,
``uart``, ``i2c`` and ``clock`` objects as arguments, so the host test suite runs them against
fakes; only ``main()`` touches the real micro:bit modules.
"""
