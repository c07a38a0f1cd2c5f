"""What the ground station learns about the vehicle it flies: what the vehicle tells (its PX4
parameters, `vehicle_params`) and what it must find out in flight (the thrust curve,
`thrust_curve`; the rotor drag and the rate loop's response, `flight_id`)."""
