-- Each robot's latest plan on a field (the map's tag, the reserved stops of robot teams) is
-- found in this index instead of a scan of the field's plans and their JSON bodies.
CREATE INDEX plans_field_robot ON plans (field_id, robot_id, id);
