"""A serial MAVLink port on the standard library (``termios``): the companion computer's UART to the flight
controller (``serial:/dev/ttyACM0:921600``, ``serial:/dev/ttyAMA0:57600``), a USB CDC port or one end of a
pty pair (socat). pymavlink's own serial class needs pyserial; this one is a ``mavutil.mavfile`` on a raw,
non-blocking file descriptor: 8N1, no flow control, the baud rate set with ``cfsetispeed``/``cfsetospeed``."""

from __future__ import annotations

import errno
import os
import termios
import tty

from pymavlink import mavutil


def _speed(baud: int) -> int:
    name = f"B{int(baud)}"
    if not hasattr(termios, name):
        raise ValueError(f"serial baud rate {baud}: not a termios speed (e.g. 57600, 115200, 921600)")
    return int(getattr(termios, name))


class TermiosSerial(mavutil.mavfile):
    """A raw serial device as a pymavlink connection."""

    def __init__(self, device: str, baud: int = 921600, source_system: int = 255, source_component: int = 0):
        speed = _speed(baud)
        try:
            fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise OSError(e.errno, f"serial device {device}: {e.strerror}") from None
        try:
            tty.setraw(fd)
            attr = termios.tcgetattr(fd)
            attr[2] &= ~(termios.CRTSCTS | termios.PARENB | termios.CSTOPB)
            attr[2] |= termios.CS8 | termios.CLOCAL | termios.CREAD
            attr[4] = attr[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attr)
        except termios.error:
            pass  # a pty takes no speed; a real UART that refuses raw mode fails on read/write
        os.set_inheritable(fd, False)
        self.device, self.baud, self._fd = device, int(baud), fd
        super().__init__(fd, device, source_system=source_system, source_component=source_component)

    def recv(self, n: int | None = None) -> bytes:
        if n is None:
            n = self.mav.bytes_needed()
        try:
            return os.read(self._fd, max(1, n))
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:  # the other end closed (pty) or the device is gone
                raise ConnectionError(f"serial device {self.device}: closed") from None
            raise

    def write(self, buf) -> int:
        data = bytes(buf)
        sent = 0
        while sent < len(data):
            try:
                sent += os.write(self._fd, data[sent:])
            except BlockingIOError:
                import select

                select.select([], [self._fd], [], 0.05)
        return sent

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError:
            pass
