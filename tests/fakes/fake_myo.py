"""A simulated Myo armband behind bleak's own backend interfaces.

``BleakClient(..., backend=cls)`` and ``BleakScanner(..., backend=cls)`` accept any
``BaseBleakClient`` / ``BaseBleakScanner`` subclass in place of the platform backend (BlueZ,
CoreBluetooth, WinRT). :class:`FakeAir` makes such subclasses bound to a set of simulated
armbands, so the driver runs through bleak's real front end (UUID resolution, callback
wrapping, the disconnected callback) with only the radio replaced.

The simulated armband follows ``myohw.h`` independently of ``handlab.devices.myo``: it serves the Myo
GATT table, parses every command written to it, forgets its modes on every disconnect, and
streams what its modes and subscriptions ask for. Time is simulated: EMG packets (2 samples)
are generated every 10 ms and IMU samples every 20 ms of simulated time, each delivered after
``latency_s`` plus seeded jitter in ``[0, jitter_s)``, in order; :meth:`FakeMyo.now` (the clock
handed to the driver) reads that arrival time while the notification callback runs. Simulated
time runs ``speed`` times faster than real time.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from typing import Any

import numpy as np
from bleak.backends.characteristic import BleakGATTCharacteristic
from bleak.backends.client import BaseBleakClient, NotifyCallback
from bleak.backends.descriptor import BleakGATTDescriptor
from bleak.backends.scanner import AdvertisementData, BaseBleakScanner
from bleak.backends.service import BleakGATTService, BleakGATTServiceCollection
from bleak.exc import BleakDeviceNotFoundError, BleakError

__all__ = ["FakeAir", "FakeMyo", "FakeBleakClient", "FakeBleakScanner",
           "emg_sample", "emg_index", "imu_raw", "imu_index", "MYO_UUID"]


def MYO_UUID(short: int) -> str:
    """MYO_SERVICE_BASE_UUID with the short id in bytes 12-13, written in network order."""
    return f"d506{short:04x}-a904-deb9-4748-2c7f4a124842"


def _sig(short: int) -> str:
    return f"0000{short:04x}-0000-1000-8000-00805f9b34fb"


INFO, FIRMWARE, COMMAND = MYO_UUID(0x0101), MYO_UUID(0x0201), MYO_UUID(0x0401)
IMU_DATA = MYO_UUID(0x0402)
EMG = tuple(MYO_UUID(s) for s in (0x0105, 0x0205, 0x0305, 0x0405))
BATTERY_LEVEL, DEVICE_NAME = _sig(0x2A19), _sig(0x2A00)

GATT_TABLE = [   # (service, [(characteristic, properties)]) as listed in myohw_services
    (_sig(0x1800), [(DEVICE_NAME, ["read", "write"])]),
    (MYO_UUID(0x0001), [(INFO, ["read"]), (FIRMWARE, ["read"]), (COMMAND, ["write"])]),
    (MYO_UUID(0x0002), [(IMU_DATA, ["notify"]), (MYO_UUID(0x0502), ["indicate"])]),
    (MYO_UUID(0x0003), [(MYO_UUID(0x0103), ["indicate"])]),
    (MYO_UUID(0x0005), [(u, ["notify"]) for u in EMG]),
    (_sig(0x180F), [(BATTERY_LEVEL, ["read", "notify"])]),
]

EMG_PACKET_S = 0.010   # 2 samples at 200 Hz
IMU_PERIOD_S = 0.020   # 50 Hz


def _int8(v: int) -> int:
    return ((v & 0xFF) ^ 0x80) - 0x80


def emg_sample(k: int) -> list[int]:
    """The 8 int8 values of EMG sample ``k``: channels 0-1 carry ``k`` (low, high byte)."""
    return [_int8(k), _int8(k >> 8)] + [_int8(k * (c + 3)) for c in range(2, 8)]


def emg_index(rows: np.ndarray) -> np.ndarray:
    """Recover the sample numbers from decoded EMG rows, shape (n, 8)."""
    r = rows.astype(np.int64)
    return (r[:, 0] & 0xFF) | ((r[:, 1] & 0xFF) << 8)


def imu_raw(m: int) -> tuple[int, ...]:
    """The 10 int16 of IMU sample ``m``: a rotation about z, 1 g on z, gyro x carries ``m``."""
    half = 0.005 * m
    return (round(math.cos(half) * 16384), 0, 0, round(math.sin(half) * 16384),
            0, 0, 2048, m & 0x7FFF, -160, 320)


def imu_index(rows: np.ndarray) -> np.ndarray:
    """Recover the sample numbers from decoded IMU rows, shape (n, 10) (gx = m / 16)."""
    return np.rint(rows[:, 7] * 16).astype(np.int64)


def build_services() -> BleakGATTServiceCollection:
    services = BleakGATTServiceCollection()
    handle = 1
    for service_uuid, chars in GATT_TABLE:
        service = BleakGATTService(None, handle, service_uuid)
        services.add_service(service)
        handle += 1
        for char_uuid, props in chars:
            char = BleakGATTCharacteristic(None, handle + 1, char_uuid, props, lambda: 20,
                                           service)
            services.add_characteristic(char)
            handle += 2
            if {"notify", "indicate"} & set(props):
                services.add_descriptor(BleakGATTDescriptor(None, handle, _sig(0x2902), char))
                handle += 1
    return services


class FakeMyo:
    """One simulated armband. Fault injection: ``drop_link_at_s`` (simulated time),
    ``outage_s``, ``refuse_connections``, ``write_block_s`` (the radio stack hangs the BLE
    thread on each write), ``corrupt_emg`` (notifications sent 15 bytes long)."""

    def __init__(self, address: str = "D4:0A:1E:00:00:01", name: str = "Myo", *,
                 rssi: int = -55, firmware: tuple[int, int, int, int] = (1, 5, 1970, 2),
                 battery_percent: int = 87, serial_number: bytes = bytes.fromhex("c0ffee123456"),
                 latency_s: float = 0.004, jitter_s: float = 0.004, speed: float = 10.0,
                 seed: int = 0) -> None:
        self.address, self.name, self.rssi = address, name, rssi
        self.firmware, self.battery_percent, self.serial_number = firmware, battery_percent, \
            serial_number
        self.latency_s, self.jitter_s, self.speed = latency_s, jitter_s, speed
        self.advertising = True
        self.events: list[tuple[Any, ...]] = []     # (kind, detail, real time)
        self.connections = 0
        self.refuse_connections = 0
        self.outage_s = 0.4
        self.drop_link_at_s: float | None = None
        self.write_block_s = 0.0
        self.corrupt_emg = 0
        self.emg_delivered: list[int] = []
        self.imu_delivered: list[int] = []
        self.sim_now = 0.0
        self._rng = np.random.default_rng(seed)
        self._client: FakeBleakClient | None = None
        self._origin: float | None = None
        self._emg_p = 0
        self._imu_m = 0
        self._last_arrival = 0.0
        self._lost_at: float | None = None
        self._forget()

    def now(self) -> float:
        """Simulated session time (s): the driver's clock."""
        return self.sim_now

    def _log(self, kind: str, detail: Any = None) -> None:
        self.events.append((kind, detail, time.perf_counter()))

    def _forget(self) -> None:
        """What a Myo forgets when the link goes: its modes and its sleep setting."""
        self.emg_mode = self.imu_mode = self.classifier_mode = 0
        self.sleep_mode = 0

    @property
    def is_connected(self) -> bool:
        return self._client is not None and self._client.is_connected

    def writes(self, since: int = 0) -> list[bytes]:
        """Commands written, in order, from event ``since`` on."""
        return [d for kind, d, _ in self.events[since:] if kind == "write"]

    def event_index(self, kind: str, occurrence: int = 1) -> int:
        hits = [i for i, (k, _, _) in enumerate(self.events) if k == kind]
        return hits[occurrence - 1]

    # -- GATT server --------------------------------------------------------------------------------

    def read(self, uuid: str) -> bytes:
        if uuid == FIRMWARE:   # myohw_fw_version_t
            return struct.pack("<4H", *self.firmware)
        if uuid == INFO:       # myohw_fw_info_t
            return struct.pack("<6sHBBBBB7x", self.serial_number, 0x0005, 0, 0, 0, 0, 1)
        if uuid == BATTERY_LEVEL:
            return bytes([self.battery_percent])
        if uuid == DEVICE_NAME:
            return self.name.encode()
        raise BleakError(f"simulated Myo: characteristic {uuid} is not readable")

    def write(self, uuid: str, data: bytes, response: bool) -> None:
        data = bytes(data)
        self._log("write", data)
        if uuid != COMMAND:
            raise BleakError(f"simulated Myo: characteristic {uuid} is not writable")
        if self.write_block_s:
            time.sleep(self.write_block_s)
        if len(data) < 2 or data[1] != len(data) - 2:   # myohw_command_header_t.payload_size
            raise BleakError(f"simulated Myo: ATT error 0x0d (bad length) for {data.hex(' ')}")
        command, body = data[0], data[2:]
        if command == 0x01 and len(body) == 3:          # myohw_command_set_mode_t
            self.emg_mode, self.imu_mode, self.classifier_mode = body
            if self._origin is None:
                self._origin = self.sim_now
            self._skip_to(self.sim_now)
        elif command == 0x09 and len(body) == 1:        # myohw_command_set_sleep_mode_t
            self.sleep_mode = body[0]

    def vibrations(self) -> list[bytes]:
        """Vibrate (0x03) and vibrate2 (0x07) commands received."""
        return [d for d in self.writes() if d[0] in (0x03, 0x07)]

    # -- link ---------------------------------------------------------------------------------------

    async def accept(self, client: FakeBleakClient) -> None:
        await asyncio.sleep(0.001)
        if self.refuse_connections > 0:
            self.refuse_connections -= 1
            self._log("refused")
            raise BleakError("simulated: le-connection-abort-by-local")
        if self.is_connected:
            raise BleakError("simulated: the Myo is connected to another central")
        if self._lost_at is not None:               # time passed while the link was down
            self.sim_now = max(self.sim_now, self._lost_at + self.outage_s)
            self._lost_at = None
        self._client = client
        self.connections += 1
        self._log("connect", self.connections)
        client.stream_task = asyncio.get_running_loop().create_task(self._stream(client))

    def hang_up(self, client: FakeBleakClient) -> None:
        """The central disconnected."""
        if self._client is client:
            self._log("disconnect")
            self._forget()
            self._client = None

    def _lose_link(self, client: FakeBleakClient) -> None:
        self._log("link_lost", self.sim_now)
        self.drop_link_at_s = None
        self._lost_at = self.sim_now
        self._forget()
        self._client = None
        client.lose_link()

    # -- streaming ----------------------------------------------------------------------------------

    def _emg_gen(self, p: int) -> float:
        assert self._origin is not None
        return self._origin + (p + 1) * EMG_PACKET_S       # when its second sample is taken

    def _imu_gen(self, m: int) -> float:
        assert self._origin is not None
        return self._origin + (m + 1) * IMU_PERIOD_S

    def _skip_to(self, t: float) -> None:
        """Packets generated while nothing was streamed are gone."""
        while self._emg_gen(self._emg_p) < t - 1e-12:
            self._emg_p += 1
        while self._imu_gen(self._imu_m) < t - 1e-12:
            self._imu_m += 1

    def _next_packet(self, client: FakeBleakClient) -> tuple[float, str] | None:
        emg_on = self.emg_mode in (2, 3) and any(u in client.notifying for u in EMG)
        imu_on = self.imu_mode in (1, 3, 4) and IMU_DATA in client.notifying
        options = []
        if emg_on:
            options.append((self._emg_gen(self._emg_p), "emg"))
        if imu_on:
            options.append((self._imu_gen(self._imu_m), "imu"))
        return min(options) if options else None

    async def _stream(self, client: FakeBleakClient) -> None:
        real0, sim0 = time.perf_counter(), self.sim_now
        while client.is_connected:
            nxt = self._next_packet(client)
            if nxt is None:
                await asyncio.sleep(0.002)
                real0, sim0 = time.perf_counter(), self.sim_now
                continue
            gen, kind = nxt
            arrival = max(self._last_arrival,
                          gen + self.latency_s + self._rng.uniform(0.0, self.jitter_s))
            if self.drop_link_at_s is not None and arrival >= self.drop_link_at_s:
                self._lose_link(client)
                return
            await asyncio.sleep(max(0.0, real0 + (arrival - sim0) / self.speed
                                    - time.perf_counter()))
            if not client.is_connected:
                return
            self._last_arrival = self.sim_now = arrival
            if kind == "emg":
                p = self._emg_p
                self._emg_p += 1
                payload = struct.pack("<16b", *emg_sample(2 * p), *emg_sample(2 * p + 1))
                if self.corrupt_emg:
                    self.corrupt_emg -= 1
                    payload = payload[:15]
                if client.notify(EMG[p % 4], payload) and len(payload) == 16:
                    self.emg_delivered += [2 * p, 2 * p + 1]
            else:
                m = self._imu_m
                self._imu_m += 1
                if client.notify(IMU_DATA, struct.pack("<10h", *imu_raw(m))):
                    self.imu_delivered.append(m)


class FakeBleakClient(BaseBleakClient):
    """bleak client backend whose radio is a :class:`FakeAir`."""

    air: FakeAir

    def __init__(self, address_or_ble_device: Any, **kwargs: Any) -> None:
        super().__init__(address_or_ble_device,
                         disconnected_callback=kwargs.pop("disconnected_callback", None),
                         timeout=kwargs.pop("timeout", 10.0), **kwargs)
        self.extra_kwargs = kwargs
        self.stream_task: asyncio.Task[None] | None = None
        self._connected = False
        self._callbacks: dict[str, NotifyCallback] = {}
        self._myo: FakeMyo | None = None

    @property
    def name(self) -> str:
        return self._myo.name if self._myo else self.address

    @property
    def mtu_size(self) -> int:
        return 23

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def notifying(self) -> set[str]:
        return set(self._callbacks)

    async def connect(self, pair: bool, **kwargs: Any) -> None:
        if self.air.adapter_error is not None:
            raise self.air.adapter_error
        myo = self.air.peripherals.get(self.address.upper())
        if myo is None:
            raise BleakDeviceNotFoundError(self.address,
                                           f"Device with address {self.address} was not found.")
        await myo.accept(self)
        self._myo = myo
        self.services = build_services()
        self._connected = True

    async def disconnect(self) -> None:
        if self._myo is not None:
            self._myo.hang_up(self)
        self._drop()

    def lose_link(self) -> None:
        """Unsolicited disconnect, as the OS reports it: bleak's callback fires."""
        self._drop()
        if self._disconnected_callback is not None:
            self._disconnected_callback()

    def _drop(self) -> None:
        self._connected = False
        self._callbacks.clear()
        task = self.stream_task
        if task is not None and task is not asyncio.current_task():
            task.cancel()

    def notify(self, uuid: str, payload: bytes) -> bool:
        callback = self._callbacks.get(uuid)
        if callback is None:
            return False
        callback(bytearray(payload))
        return True

    def _require(self) -> FakeMyo:
        if not self._connected or self._myo is None:
            raise BleakError("simulated: not connected")
        return self._myo

    async def pair(self, *args: Any, **kwargs: Any) -> None:
        return None

    async def unpair(self) -> None:
        return None

    async def read_gatt_char(self, characteristic: BleakGATTCharacteristic, *,
                             use_cached: bool = False, **kwargs: Any) -> bytearray:
        myo = self._require()
        await asyncio.sleep(0)
        return bytearray(myo.read(characteristic.uuid))

    async def write_gatt_char(self, characteristic: BleakGATTCharacteristic, data: Any,
                              response: bool) -> None:
        myo = self._require()
        await asyncio.sleep(0)
        myo.write(characteristic.uuid, bytes(data), response)

    async def start_notify(self, characteristic: BleakGATTCharacteristic,
                           callback: NotifyCallback, **kwargs: Any) -> None:
        myo = self._require()
        if not {"notify", "indicate"} & set(characteristic.properties):
            raise BleakError(f"simulated: {characteristic.uuid} cannot notify")
        self._callbacks[characteristic.uuid] = callback
        myo._log("subscribe", characteristic.uuid)

    async def stop_notify(self, characteristic: BleakGATTCharacteristic) -> None:
        myo = self._require()
        self._callbacks.pop(characteristic.uuid, None)
        myo._log("unsubscribe", characteristic.uuid)

    async def read_gatt_descriptor(self, descriptor: BleakGATTDescriptor, *,
                                   use_cached: bool = False, **kwargs: Any) -> bytearray:
        raise BleakError("simulated: descriptors are not served")

    async def write_gatt_descriptor(self, descriptor: BleakGATTDescriptor, data: Any) -> None:
        raise BleakError("simulated: descriptors are not served")


class FakeBleakScanner(BaseBleakScanner):
    """bleak scanner backend that hears the advertising armbands of a :class:`FakeAir`."""

    air: FakeAir

    def __init__(self, detection_callback: Any, service_uuids: Any,
                 scanning_mode: str = "active", **kwargs: Any) -> None:
        super().__init__(detection_callback, service_uuids)
        self._timers: list[asyncio.TimerHandle] = []

    async def start(self) -> None:
        if self.air.adapter_error is not None:
            raise self.air.adapter_error
        self.seen_devices = {}
        self.air.scans += 1
        loop = asyncio.get_running_loop()
        for myo in self.air.peripherals.values():
            if myo.advertising:
                self._timers.append(loop.call_later(self.air.advertise_delay_s,
                                                    self._advertise, myo))

    async def stop(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()

    def _advertise(self, myo: FakeMyo) -> None:
        adv = AdvertisementData(local_name=myo.name, manufacturer_data={}, service_data={},
                                service_uuids=[MYO_UUID(0x0001)], tx_power=None,
                                rssi=myo.rssi, platform_data=())
        if self.is_allowed_uuid(adv.service_uuids):
            device = self.create_or_update_device(myo.address, myo.address, myo.name, myo, adv)
            self.call_detection_callbacks(device, adv)


class FakeAir:
    """The radio environment: armbands in range, and backend classes bound to them.

    Parameters
    ----------
    *peripherals : FakeMyo
    adapter_error : Exception or None
        Raised by every scan and connection, as the OS stack would without an adapter.
    """

    def __init__(self, *peripherals: FakeMyo, adapter_error: BaseException | None = None,
                 advertise_delay_s: float = 0.005) -> None:
        self.peripherals = {p.address.upper(): p for p in peripherals}
        self.adapter_error = adapter_error
        self.advertise_delay_s = advertise_delay_s
        self.scans = 0
        self.client_backend: type[FakeBleakClient] = type(
            "FakeBleakClient", (FakeBleakClient,), {"air": self})
        self.scanner_backend: type[FakeBleakScanner] = type(
            "FakeBleakScanner", (FakeBleakScanner,), {"air": self})
