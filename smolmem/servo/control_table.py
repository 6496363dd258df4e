"""The STS3215's control table as the servo holds it: field addresses and sizes, which region (EEPROM below
address 40, RAM from 40), which fields are read-only, the sign-magnitude fields, and factory defaults.

From Feetech's STS/SMS manual (the same addresses LeRobot's `motors/feetech/tables.py` uses). Values are
little-endian; the emulator and the drivers both read them through this table, so a name means one thing.
"""

from __future__ import annotations

from dataclasses import dataclass

EEPROM_END = 40  # addresses below live in EEPROM (kept across power cycles; writable only with Lock = 0)
TABLE_SIZE = 90
STS3215_MODEL = 777
RESOLUTION = 4096


@dataclass(frozen=True)
class Field:
    name: str
    address: int
    size: int
    read_only: bool = False
    sign_bit: int | None = None  # sign-magnitude: this bit is the sign

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END


FIELDS = {f.name: f for f in [
    Field("Firmware_Major_Version", 0, 1, read_only=True),
    Field("Firmware_Minor_Version", 1, 1, read_only=True),
    Field("Model_Number", 3, 2, read_only=True),
    Field("ID", 5, 1),
    Field("Baud_Rate", 6, 1),
    Field("Return_Delay_Time", 7, 1),
    Field("Response_Status_Level", 8, 1),
    Field("Min_Position_Limit", 9, 2),
    Field("Max_Position_Limit", 11, 2),
    Field("Max_Temperature_Limit", 13, 1),
    Field("Max_Voltage_Limit", 14, 1),
    Field("Min_Voltage_Limit", 15, 1),
    Field("Max_Torque_Limit", 16, 2),
    Field("Phase", 18, 1),
    Field("Unloading_Condition", 19, 1),
    Field("LED_Alarm_Condition", 20, 1),
    Field("P_Coefficient", 21, 1),
    Field("D_Coefficient", 22, 1),
    Field("I_Coefficient", 23, 1),
    Field("Minimum_Startup_Force", 24, 2),
    Field("CW_Dead_Zone", 26, 1),
    Field("CCW_Dead_Zone", 27, 1),
    Field("Protection_Current", 28, 2),
    Field("Angular_Resolution", 30, 1),
    Field("Homing_Offset", 31, 2, sign_bit=11),
    Field("Operating_Mode", 33, 1),
    Field("Protective_Torque", 34, 1),
    Field("Protection_Time", 35, 1),
    Field("Overload_Torque", 36, 1),
    Field("Velocity_closed_loop_P_proportional_coefficient", 37, 1),
    Field("Over_Current_Protection_Time", 38, 1),
    Field("Velocity_closed_loop_I_integral_coefficient", 39, 1),
    Field("Torque_Enable", 40, 1),
    Field("Acceleration", 41, 1),
    Field("Goal_Position", 42, 2, sign_bit=15),
    Field("Goal_Time", 44, 2),
    Field("Goal_Velocity", 46, 2, sign_bit=15),
    Field("Torque_Limit", 48, 2),
    Field("Lock", 55, 1),
    Field("Present_Position", 56, 2, read_only=True, sign_bit=15),
    Field("Present_Velocity", 58, 2, read_only=True, sign_bit=15),
    Field("Present_Load", 60, 2, read_only=True, sign_bit=10),
    Field("Present_Voltage", 62, 1, read_only=True),  # 0.1 V
    Field("Present_Temperature", 63, 1, read_only=True),  # deg C
    Field("Status", 65, 1, read_only=True),
    Field("Moving", 66, 1, read_only=True),
    Field("Present_Current", 69, 2, read_only=True),  # 6.5 mA per unit
    Field("Goal_Position_2", 71, 2, read_only=True),
    Field("Maximum_Acceleration", 85, 1),
]}
READ_ONLY = {a for f in FIELDS.values() if f.read_only for a in range(f.address, f.address + f.size)}
CURRENT_MA_PER_UNIT = 6.5

# Factory values of an STS3215 (12 V variant unless told otherwise)
DEFAULTS = {
    "Firmware_Major_Version": 3, "Firmware_Minor_Version": 10, "Model_Number": STS3215_MODEL, "ID": 1, "Baud_Rate": 0,
    "Return_Delay_Time": 0, "Response_Status_Level": 1, "Min_Position_Limit": 0, "Max_Position_Limit": 4095,
    "Max_Temperature_Limit": 70, "Max_Voltage_Limit": 140, "Min_Voltage_Limit": 40, "Max_Torque_Limit": 1000,
    "Unloading_Condition": 44, "LED_Alarm_Condition": 47, "P_Coefficient": 32, "D_Coefficient": 32,
    "I_Coefficient": 0, "Minimum_Startup_Force": 16, "CW_Dead_Zone": 1, "CCW_Dead_Zone": 1, "Protection_Current": 500,
    "Angular_Resolution": 1, "Homing_Offset": 0, "Operating_Mode": 0, "Protective_Torque": 20, "Protection_Time": 200,
    "Overload_Torque": 80, "Torque_Enable": 0, "Acceleration": 0, "Goal_Position": 2048, "Torque_Limit": 1000,
    "Lock": 1, "Present_Position": 2048, "Present_Voltage": 120, "Present_Temperature": 28, "Maximum_Acceleration": 254,
}
BAUD_RATES = {0: 1_000_000, 1: 500_000, 2: 250_000, 3: 128_000, 4: 115_200, 5: 57_600, 6: 38_400, 7: 19_200}


def encode(field: Field, value: int) -> bytes:
    """A field's value as the servo stores it (sign-magnitude where the field has a sign bit)."""
    if field.sign_bit is not None and value < 0:
        value = (-value & ((1 << field.sign_bit) - 1)) | (1 << field.sign_bit)
    return int(value & ((1 << (8 * field.size)) - 1)).to_bytes(field.size, "little")


def decode(field: Field, data: bytes) -> int:
    value = int.from_bytes(data[: field.size], "little")
    if field.sign_bit is not None and value & (1 << field.sign_bit):
        return -(value & ((1 << field.sign_bit) - 1))
    return value


def factory_table(servo_id: int, overrides: dict[str, int] | None = None) -> bytearray:
    table = bytearray(TABLE_SIZE)
    for name, value in {**DEFAULTS, "ID": servo_id, **(overrides or {})}.items():
        f = FIELDS[name]
        table[f.address:f.address + f.size] = encode(f, value)
    return table
