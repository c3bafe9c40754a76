"""The emulators: one device host on a pty (`host.PtyDevice`: bytes, wire timing, faults),
one front end per protocol (`board.BoardFirmware`: our board's link protocol;
`dxl2.Protocol2Bus` and `dxl1.Protocol1Bus`: a Dynamixel servo bus), and one arm behind them
all (`arm.ServoArm`; the MuJoCo arm is `minarm_mj.physics_arm.PhysicsArm`)."""
