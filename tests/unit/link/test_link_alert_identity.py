"""An alert output (``--alert-to udpout:...``): STATUSTEXT under the monitor's id, or explicitly as the vehicle's."""

from __future__ import annotations

from linkframes import recv_all

from skydrift.telemetry.link import MavlinkLink


def test_udpout_alert_output_sends_with_the_monitor_id_or_as_the_vehicle(udp_socket):
    gcs = udp_socket()
    host, port = gcs.getsockname()
    with MavlinkLink(f"udpout:{host}:{port}") as out:
        assert out.send_statustext("skydrift: one", 4)
        assert out.send_statustext("skydrift: two", 2)
        assert out.send_statustext("skydrift: as the vehicle", 4, as_system=7)
        assert not out.send_statustext("bad id", 4, as_system=0)  # refused, counted
        assert out.stats.sends_refused == 1
    got = recv_all(gcs)
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.get_seq(), m.severity, m.text) for m in got] == [
        (255, 191, 0, 4, "skydrift: one"),
        (255, 191, 1, 2, "skydrift: two"),
        (7, 191, 0, 4, "skydrift: as the vehicle"),  # component 191 stays the monitor's; its own sequence
    ]
