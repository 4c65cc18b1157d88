"""``cotrans identify``: measure the cell the controller will run on (its velocity loop, the sensor's
noise and drift, the tool's load) through the bridge, as the controller talks to it.

``estimators`` holds the pure numpy fits, ``procedure`` the steps that move the robot and record,
``zenoh_cell`` the link to the bridge over Zenoh, ``report`` the JSON and the profile fragment.
"""
