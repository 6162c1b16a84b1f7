"""Road FMU: a road profile of mrcosim.physics.road under a wheel at constant speed."""
from mrcosim.fmi_slave import SpecSlave
from mrcosim.physics.road import check_extent, host_time, make_road
from mrcosim.spec import ROAD


class Road(SpecSlave):
    spec = ROAD

    def setup(self, params):
        self.road = make_road(None, params)
        check_extent(self.road, self._stop_time)   # refused at setup, not after minutes of grid growth
        self.t = host_time(self._time)   # the host's time on the Road's nanosecond clock (road.py)

    def advance(self, t, h, inputs):
        # outputs are computed when read (fmi_slave); reaching the new distance here makes a road that cannot
        # go there (beyond its grid bound) refuse this step, as the native Road does, not a later getReal
        t_next = host_time(t + h)
        self.road.height_at(t_next)
        self.t = t_next

    def compute_outputs(self, inputs):
        return {"road_height": self.road.height_at(self.t),
                "road_velocity": self.road.velocity_at(self.t),
                "distance": self.road.distance(self.t)}
