name: g1_standing
description: >
  G1 stands in double support for 5 s with the SEIKO Controller: no fall, the soles carry the
  weight (327 N less the feet below the ankle sensors).
robot: g1
duration: 5.0
controller: seiko
initial: {contacts: [left_foot, right_foot]}
events: []
