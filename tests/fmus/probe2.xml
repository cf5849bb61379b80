<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="probe2" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f002}"
  description="conformance probe: bouncing ball, time event, every FMI 2.0 type, resources, termination, doStep error"
  generationTool="fmulink tests" numberOfEventIndicators="1">
  <ModelExchange modelIdentifier="probe2" canGetAndSetFMUstate="false"/>
  <CoSimulation modelIdentifier="probe2" canHandleVariableCommunicationStepSize="true"/>
  <TypeDefinitions>
    <SimpleType name="Phase">
      <Enumeration>
        <Item name="before" value="1"/>
        <Item name="after" value="2"/>
      </Enumeration>
    </SimpleType>
  </TypeDefinitions>
  <DefaultExperiment startTime="0" stopTime="2"/>
  <ModelVariables>
    <ScalarVariable name="h" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="1"/></ScalarVariable>
    <ScalarVariable name="v" valueReference="1" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(h)" valueReference="2" causality="local" variability="continuous"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="der(v)" valueReference="3" causality="local" variability="continuous"><Real derivative="2"/></ScalarVariable>
    <ScalarVariable name="g" valueReference="4" causality="parameter" variability="fixed" initial="exact"><Real start="9.81"/></ScalarVariable>
    <ScalarVariable name="e" valueReference="5" causality="parameter" variability="tunable" initial="exact"><Real start="0.7" min="0" max="1"/></ScalarVariable>
    <ScalarVariable name="stop_at" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="1e9"/></ScalarVariable>
    <ScalarVariable name="fail_at" valueReference="7" causality="parameter" variability="fixed" initial="exact"><Real start="1e9"/></ScalarVariable>
    <ScalarVariable name="offset" valueReference="8" causality="output" variability="constant" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="t_event" valueReference="9" causality="parameter" variability="fixed" initial="exact"><Real start="0.5"/></ScalarVariable>
    <ScalarVariable name="a" valueReference="10" causality="input" variability="continuous"><Real start="0" min="-50" max="50"/></ScalarVariable>
    <ScalarVariable name="bounces" valueReference="0" causality="output" variability="discrete" initial="exact"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="phase" valueReference="1" causality="output" variability="discrete" initial="exact"><Enumeration declaredType="Phase" start="1"/></ScalarVariable>
    <ScalarVariable name="late" valueReference="0" causality="output" variability="discrete" initial="exact"><Boolean start="false"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1"/>
      <Unknown index="2"/>
      <Unknown index="9"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
    </Outputs>
    <Derivatives>
      <Unknown index="3"/>
      <Unknown index="4"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="3"/>
      <Unknown index="4"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
