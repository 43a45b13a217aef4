"""The attacker, one for both worlds: the threat catalog (what an attack does to a
sender's beacons) and the strategy (where, from when, with which probability). It sees
what an attacker could observe, never the truth of the world."""
