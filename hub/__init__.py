"""The services between the console and the robots: the jsonblob-style blob server and the embedded
MQTT broker. Top floor: nothing in the project imports this package except the composition roots."""
