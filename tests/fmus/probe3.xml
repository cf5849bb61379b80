<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="probe3" instantiationToken="{0b6f5a4e-2f43-4a7e-9d0e-5c3f1e0a3003}"
  description="conformance probe: every FMI 3.0 numeric type, arrays, time events, resources, termination"
  generationTool="fmulink tests">
  <ModelExchange modelIdentifier="probe3" needsCompletedIntegratorStep="false"/>
  <CoSimulation modelIdentifier="probe3" canHandleVariableCommunicationStepSize="true"/>
  <TypeDefinitions>
    <EnumerationType name="Level">
      <Item name="low" value="1"/>
      <Item name="mid" value="2"/>
      <Item name="high" value="3"/>
    </EnumerationType>
  </TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="x" valueReference="1" causality="output" variability="continuous" initial="exact" start="1"/>
    <Float64 name="der(x)" valueReference="2" causality="local" variability="continuous" derivative="1"/>
    <Float64 name="u" valueReference="3" causality="input" variability="continuous" start="0"/>
    <Float32 name="f32" valueReference="4" causality="output" variability="continuous"/>
    <Int8 name="i8" valueReference="5" causality="output" variability="discrete"/>
    <UInt8 name="u8" valueReference="6" causality="output" variability="discrete"/>
    <Int16 name="i16" valueReference="7" causality="output" variability="discrete"/>
    <UInt16 name="u16" valueReference="8" causality="output" variability="discrete"/>
    <Int32 name="i32" valueReference="9" causality="output" variability="discrete"/>
    <UInt32 name="u32" valueReference="10" causality="output" variability="discrete"/>
    <Int64 name="i64" valueReference="11" causality="output" variability="discrete"/>
    <UInt64 name="u64" valueReference="12" causality="output" variability="discrete"/>
    <Boolean name="flag" valueReference="13" causality="output" variability="discrete"/>
    <Enumeration name="level" valueReference="14" declaredType="Level" causality="output" variability="discrete"/>
    <Float64 name="arr" valueReference="15" causality="output" variability="continuous"><Dimension start="3"/></Float64>
    <Int32 name="mat" valueReference="16" causality="output" variability="discrete"><Dimension start="2"/><Dimension start="2"/></Int32>
    <Int32 name="n" valueReference="17" causality="local" variability="discrete"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1"/>
    <Output valueReference="4"/>
    <Output valueReference="5"/>
    <Output valueReference="6"/>
    <Output valueReference="7"/>
    <Output valueReference="8"/>
    <Output valueReference="9"/>
    <Output valueReference="10"/>
    <Output valueReference="11"/>
    <Output valueReference="12"/>
    <Output valueReference="13"/>
    <Output valueReference="14"/>
    <Output valueReference="15"/>
    <Output valueReference="16"/>
    <ContinuousStateDerivative valueReference="2"/>
  </ModelStructure>
</fmiModelDescription>
