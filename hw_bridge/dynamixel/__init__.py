"""The direct servo-bus back end: DynamixelBridge over the vendor SDK (`bridge.py`, `access.py`),
the bus file (`bus_file.py`), calibration (`calibration.py`), the two generations' control
tables (`tables.py`) and the device-side packets the emulators use (`packets.py`)."""
